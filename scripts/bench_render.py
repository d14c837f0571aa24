"""MuJoCo vs pyrender on the same gen_data scene states, each backend in its own process.

Renders the scenes of a small gen_data plan with the passes gen_data uses (rgb + depth, then each target
alone for masks) at 640x480, and single-object 160x160 crops as training does, with colour and as depth
alone (``render_poses(rgb=False)``: silhouettes, as the tracker renders them). Prints frames/s per
backend, with the scenes' shadows off and on (``scene.p_shadow`` decides how many scenes cast them); the
default backend (conf/renderer) is the faster one.

    python scripts/bench_render.py [frames=150]
"""

from __future__ import annotations

import multiprocessing as mp
import sys
import time

import numpy as np

from rgbtrack.cli import script_keys


def _bench(backend: str, n_frames: int, shadows: bool) -> dict:
    from rgbtrack.cli import builtin_object
    from rgbtrack.config import conf_defaults
    from rgbtrack.data.objects import load_object
    from rgbtrack.data.synth.assets import build_pool
    from rgbtrack.data.synth.scenes import SceneConfig, scene_rng, training_scene
    from rgbtrack.geometry.crop import box_3d, crop_K, crop_window
    from rgbtrack.render import make_renderer

    objects = [load_object(builtin_object(n), units="m") for n in ("box", "can", "bottle")]
    pool = build_pool(objects, np.random.default_rng(0))
    cfg = SceneConfig.from_config()
    frames = []
    scene = 0
    while len(frames) < n_frames:
        frames += list(training_scene(pool, cfg, scene_rng(0, scene, "train"), cfg.images_per_scene, photos=[]))
        scene += 1
    frames = frames[:n_frames]
    for f in frames:  # every light casts shadows, or none does
        for light in f.state.lights:
            light.cast_shadow = shadows
    # the backend with the arguments its conf/renderer option gives it (what gen_data and training use)
    r = make_renderer(backend, **{**(conf_defaults(f"renderer/{backend}.yaml").get("args") or {}), "shadows": shadows})
    r.set_meshes([p.mesh for p in pool])
    r.render(frames[0].state, mask_ids=frames[0].target_ids, amodal=True)
    t0 = time.perf_counter()
    for f in frames:
        r.render(f.state, mask_ids=f.target_ids, amodal=True)
    scene_fps = n_frames / (time.perf_counter() - t0)
    # crops: the first target of each frame, rendered into its box_3d window at 160x160, with colour (the
    # networks' crops) and without (silhouettes: the tracker's tests, registration's ranking, the template bank)
    crops = []
    for f in frames:
        t = f.target_ids[0]
        T = f.state.T_cam_mesh[t]
        box = box_3d(f.state.K, T[:3, 3], pool[t].diameter * 1.2 / 2)
        crops.append((t, T[None], crop_K(f.state.K, crop_window(box, (160, 160)))))
    fps = {}
    for rgb in (True, False, True, False):  # interleaved: a machine whose speed drifts slows both
        t0 = time.perf_counter()
        for t, T, K in crops:
            r.render_poses(t, T, K, 160, 160, rgb=rgb)
        fps.setdefault(rgb, []).append(n_frames / (time.perf_counter() - t0))
    return {"backend": backend, "shadows": shadows, "scene_fps": scene_fps, "crop_fps": float(np.mean(fps[True])),
            "silhouette_fps": float(np.mean(fps[False])),
            "passes": float(np.mean([1 + len(f.target_ids) for f in frames]))}


def main(argv: list[str]) -> None:
    args = script_keys(argv, {"frames": "150"}, "bench_render", __doc__)
    n_frames = int(args["frames"])
    ctx = mp.get_context("spawn")
    res = {}
    for backend in ("mujoco", "pyrender"):
        for shadows in (False, True):
            with ctx.Pool(1) as pool:
                res[backend, shadows] = pool.apply(_bench, (backend, n_frames, shadows))
    for (b, sh), r in res.items():
        print(f"{b:9s} shadows {'on ' if sh else 'off'} scenes 640x480 ({r['passes']:.2f} passes/frame): "
              f"{r['scene_fps']:6.1f} frames/s   crops 160x160: {r['crop_fps']:6.1f} /s, "
              f"depth alone {r['silhouette_fps']:6.1f} /s (x{r['silhouette_fps'] / r['crop_fps']:.2f})")
    for b in ("mujoco", "pyrender"):
        print(f"{b} shadows cost: x{res[b, False]['scene_fps'] / res[b, True]['scene_fps']:.2f} scene time")
    ratio = res["mujoco", False]["scene_fps"] / res["pyrender", False]["scene_fps"]
    print(f"mujoco/pyrender scene ratio {ratio:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
