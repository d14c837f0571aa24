"""Tracking speed on the CPU: frames/s with and without recovery, registration seconds, time per stage.

    python scripts/bench_track.py [bundle=FILE] [seq=DIR] [threads=N] [KEY=VALUE track overrides ...]
        (e.g. precision=fp32|bf16, batch_size=32, register.keep=4)

Without seq, one 640x480 tracking sequence of the shipped box (fast motion, a full occlusion, leaving the
frame) is made with gen_data in a temporary folder. Frames are decoded before timing (file reading is not
tracking). fps = tracked frames / their wall time, recovery frames included (registration is timed
apart). Last line: ``fps X register_s Y`` with recovery on.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

from rgbtrack.cli import SHIPPED_BUNDLE, compose, split_keys
from rgbtrack.data.layouts import GEN_PATHS
from rgbtrack.infer.build import build_estimator
from rgbtrack.infer.session import Tracker
from rgbtrack.infer.sources import open_input

STAGES = ("filter", "render", "mask_tracker", "networks", "features", "contour", "checks", "recovery")


def run_mode(cfg, inp, frames, est):
    """The public tracker over the decoded frames, as a camera loop runs it."""
    tracker = Tracker(cfg, est, inp.K)
    t0 = time.perf_counter()
    tracker.start(frames[0], inp.first_mask)
    register_s = time.perf_counter() - t0
    results, t_frames = [], []
    t_all = time.perf_counter()
    for rgb in frames[1:]:
        t = time.perf_counter()
        results.append(tracker.step(rgb).details)
        t_frames.append(time.perf_counter() - t)
    wall = time.perf_counter() - t_all
    per_state = {}
    for r, dt in zip(results, t_frames, strict=True):
        n, s = per_state.get(r.state.value, (0, 0.0))
        per_state[r.state.value] = (n + 1, s + dt)
    stages = {k: 1000 * np.mean([r.times.get(k, 0.0) for r in results]) for k in STAGES}
    return {"fps": len(results) / wall, "register_s": register_s, "per_state": per_state, "stages_ms": stages}


def main(argv):
    args, overrides = split_keys(argv, {"bundle": str(SHIPPED_BUNDLE), "seq": "", "threads": ""})
    if args["threads"]:
        torch.set_num_threads(int(args["threads"]))
    with tempfile.TemporaryDirectory() as tmp:
        seq = args["seq"]
        if not seq:
            subprocess.run([sys.executable, "-m", "rgbtrack.gen_data", "n=1", "mode=sequence", "object_set=box",
                            f"out={tmp}/data", "progress=false"], check=True, stdout=subprocess.DEVNULL)
            seq = f"{tmp}/data/{GEN_PATHS['sequence'].format(scene_id=0)}"
        cfgs = {mode: compose("track", [f"seq={seq}", f"bundle={args['bundle']}", f"out={tmp}/out", f"mode={mode}",
                                        *overrides]) for mode in ("no_recovery", "rgbtrack")}
        cfg = cfgs["rgbtrack"]
        inp = open_input(seq, units="m" if not args["seq"] else str(cfg.units), obj_id=int(cfg.obj_id),
                         mesh=cfg.mesh)
        frames = [inp.rgb(i) for i in range(len(inp))]
        est = build_estimator(cfg, inp.objects)
        h, w = frames[0].shape[:2]
        print(f"{len(frames)} frames {w}x{h}, {torch.get_num_threads()} torch threads, "
              f"CPU {torch.backends.cpu.get_cpu_capability()}, networks in {est.refiner.precision}, "
              f"batch {est.refiner.batch_size}, bundle {args['bundle']}")
        out = {}
        for mode, c in cfgs.items():
            r = out[mode] = run_mode(c, inp, frames, est)
            states = ", ".join(f"{k} {n} frames {n / s:.1f} fps" for k, (n, s) in r["per_state"].items())
            stages = ", ".join(f"{k} {v:.1f}" for k, v in r["stages_ms"].items() if v > 0)
            print(f"{mode}: {r['fps']:.1f} fps ({states}); ms per frame: {stages}; register {r['register_s']:.2f} s")
    r = out["rgbtrack"]
    print(f"fps {r['fps']:.1f} register_s {r['register_s']:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
