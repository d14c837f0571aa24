"""gen_data's images/s against a raw render loop of the same scene states, in one process and run.

The raw loop renders exactly what gen_data rendered (same meshes, poses, lights; the same passes: rgb,
depth, per-object masks) with no sampling, physics, compositing or writing. Last line: ``ratio X``.

    python scripts/bench_gen_data.py [n=1000] [renderer=mujoco|pyrender] [scene=default|small|near]

The job is the one ``python -m rgbtrack.gen_data`` builds (conf/gen_data.yaml: the demo objects, the
renderer group's backend and arguments, the scene group's ranges), written to a temporary folder.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rgbtrack.cli import compose, script_keys
from rgbtrack.data.synth import job as gen
from rgbtrack.gen_data import job_from_config


def raw_scene(renderer, look, frames) -> float:
    """Seconds to render one scene's frames, its textures uploaded as gen_data does (part of rendering)."""
    t0 = time.perf_counter()
    gen.apply_look(renderer, look, frames)
    for f in frames:
        renderer.render(f.state, mask_ids=f.target_ids, amodal=True)
    return time.perf_counter() - t0


def main(argv: list[str]) -> None:
    # renderer, scene: conf/renderer and conf/scene group options
    args = script_keys(argv, {"n": "1000", "renderer": "mujoco", "scene": "default"}, "bench_gen_data", __doc__)
    with tempfile.TemporaryDirectory() as tmp:
        job = job_from_config(compose("gen_data", [
            f"n={int(args['n'])}", f"out={Path(tmp) / 'gen'}", "object_set=demo", f"renderer={args['renderer']}",
            f"scene={args['scene']}", "workers=1", "progress=false"]))
        # gen_data's one-worker run, step by step as gen.run takes it, each scene followed by the raw loop
        # over the same scene: a machine whose speed drifts during the run (VMs do, by 20 %) then slows both
        t0 = time.perf_counter()
        objects = gen.prepare(job)
        gen._init_worker(job, objects)
        t_start = time.perf_counter() - t0
        pool, renderer, photos = gen._W["pool"], gen._W["renderer"], gen._W["photos"]
        t_gen, t_raw, n_frames, passes = t_start, 0.0, 0, []
        for task in gen.plan(job, 0):
            t0 = time.perf_counter()
            n_frames += gen.make_scene(task)["frames"]
            t_gen += time.perf_counter() - t0
            _, look, frames = gen.scene_content(job, pool, photos, len(objects), *task)
            t_raw += raw_scene(renderer, look, frames)
            passes += [1 + len(f.target_ids) for f in frames]

    print(f"renderer {args['renderer']}, {job.scene.width}x{job.scene.height}, {n_frames} images, "
          f"{np.mean(passes):.2f} render passes per image")
    print(f"gen_data  {n_frames / t_gen:7.1f} images/s  (start-up {t_start:.1f} s, sampling, physics, render, "
          f"write)")
    print(f"raw loop  {n_frames / t_raw:7.1f} images/s  (render passes only)")
    print(f"ratio {t_raw / t_gen:.3f}")


if __name__ == "__main__":
    main(sys.argv[1:])
