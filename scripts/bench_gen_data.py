"""gen_data's images/s against a raw render loop of the same scene states, in one process and run.

The raw loop renders exactly what gen_data rendered (same meshes, poses, lights; the same passes: rgb,
depth, per-object masks) with no sampling, physics, compositing or writing. Last line: ``ratio X``.

    python scripts/bench_gen_data.py [--n 200] [--renderer mujoco|pyrender] [--scene default|small|near]

The job is the one ``python -m rgbtrack.gen_data`` builds (conf/gen_data.yaml: the demo objects, the
renderer group's backend and arguments, the scene group's ranges), written to a temporary folder.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from rgbtrack.cli import compose
from rgbtrack.data.synth import job as gen
from rgbtrack.gen_data import job_from_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--renderer", default="mujoco", help="conf/renderer group option")
    ap.add_argument("--scene", default="default", help="conf/scene group option")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        # one worker: gen_data then renders in this process, whose pool and renderer are re-used below
        job = job_from_config(compose("gen_data", [
            f"n={args.n}", f"out={Path(tmp) / 'gen'}", "object_set=demo", f"renderer={args.renderer}",
            f"scene={args.scene}", "workers=1", "progress=false"]))
        t0 = time.perf_counter()
        summary = gen.run(job)
        t_gen = time.perf_counter() - t0

    # the same scenes again (not timed), then only their renders, with each scene's textures uploaded as
    # gen_data does (timed: part of rendering a scene)
    pool, renderer, photos = gen._W["pool"], gen._W["renderer"], gen._W["photos"]
    scenes = [gen.scene_content(job, pool, photos, len(gen._W["objects"]), scene_id, n_frames)[1:]
              for scene_id, n_frames in gen.plan(job, 0)]
    frames = [f for _, fs in scenes for f in fs]
    for f in frames[:5]:  # warm-up
        renderer.render(f.state, mask_ids=f.target_ids, amodal=True)
    t0 = time.perf_counter()
    for look, fs in scenes:
        gen.apply_look(renderer, look, fs)
        for f in fs:
            renderer.render(f.state, mask_ids=f.target_ids, amodal=True)
    t_raw = time.perf_counter() - t0

    gen_ips, raw_ips = summary["images"] / t_gen, len(frames) / t_raw
    passes = np.mean([1 + len(f.target_ids) for f in frames])
    print(f"renderer {args.renderer}, {job.scene.width}x{job.scene.height}, {len(frames)} images, "
          f"{passes:.2f} render passes per image")
    print(f"gen_data  {gen_ips:7.1f} images/s  (whole run: start-up, sampling, physics, render, write)")
    print(f"raw loop  {raw_ips:7.1f} images/s  (render passes only)")
    print(f"ratio {gen_ips / raw_ips:.3f}")


if __name__ == "__main__":
    main()
