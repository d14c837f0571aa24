"""Registration's seconds and accuracy against its batch size and hypothesis count, on held-out first frames.

    python scripts/bench_register.py [bundle=FILE] [data=data/box_sequences] [n=4] [batches=16,32,64,128,256]
        [grids=252,126,72,36] [threads=N] [KEY=VALUE track overrides ...]

The first frame (image, K, first mask) of each of the first ``n`` new-pool sequences (``rgbtrack.eval.heldout``:
a seed pool the bundle was not trained on) is registered as ``python -m rgbtrack.track`` registers it. The
ground truth scores the result only. Two sweeps: every batch size (hypotheses per network call) on the
full 252-rotation grid, then every grid at the fastest batch. Grids are FoundationPose's icosphere views
times in-plane rotations (``register.views``, ``register.inplane``): 252 = 42 x 6 (the default), 126 =
42 x 3, 72 = 12 x 6, 36 = 12 x 3. One untimed registration warms up each setting. Per row: median seconds,
mean ADD-S (mm), the fraction within 0.1 of the diameter, and the median symmetry-aware rotation error.
Last line: ``register_s X`` (the default setting's median).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

from rgbtrack.cli import SHIPPED_BUNDLE, compose, split_keys
from rgbtrack.data.demo_layout import DemoSequence
from rgbtrack.data.layouts import GEN_PATHS
from rgbtrack.errors import RgbtrackError, main_guard
from rgbtrack.eval.heldout import make_sequence_sets
from rgbtrack.geometry.pose_error import adds
from rgbtrack.infer.estimator import Observation
from rgbtrack.infer.pipeline import build_estimator, registrar
from rgbtrack.infer.register import Registrar
from rgbtrack.infer.sources import open_input
from rgbtrack.train.perturb import symmetric_rotation_error

# rotations: (register.views, register.inplane)
GRIDS = {252: (1, 6), 126: (1, 3), 72: (0, 6), 36: (0, 3)}


def first_frames(seq_dirs: list[Path]) -> list[tuple[Observation, np.ndarray]]:
    """(observation of frame 0, ground-truth T_cam_obj (4, 4) of the user mesh) per sequence."""
    out = []
    for sd in seq_dirs:
        inp = open_input(sd, units="m")
        out.append((Observation(inp.rgb(0), inp.K, mask=inp.first_mask, source=str(sd)), DemoSequence(sd).gt_pose(0)))
    return out


def run_setting(reg: Registrar, frames, obj) -> dict:
    """Registers the first frame once untimed, then every frame timed; -> seconds and errors (centred frame)."""
    pts = obj.model_points()
    reg(frames[0][0], 0)
    secs, errs, rots = [], [], []
    for obs, gt in frames:
        t = time.perf_counter()
        r = reg(obs, 0)
        secs.append(time.perf_counter() - t)
        T, G = r.T_cam_obj, obj.to_centred(gt)
        errs.append(adds(T[:3, :3], T[:3, 3], G[:3, :3], G[:3, 3], pts))
        rots.append(np.rad2deg(symmetric_rotation_error(T[None, :3, :3], G[:3, :3], obj.symmetries)[0]))
    errs = np.array(errs)
    return {"s": float(np.median(secs)), "adds_mm": 1000 * float(errs.mean()),
            "within": float(np.mean(errs < 0.1 * obj.diameter)), "rot_deg": float(np.median(rots)),
            "hypotheses": r.hypotheses}


def main(argv: list[str]) -> None:
    args, overrides = split_keys(argv, {"bundle": str(SHIPPED_BUNDLE), "data": "data/box_sequences", "n": "4",
                                        "batches": "16,32,64,128,256", "grids": ",".join(map(str, GRIDS)),
                                        "threads": ""})
    if args["threads"]:
        torch.set_num_threads(int(args["threads"]))
    grids = [int(g) for g in args["grids"].split(",")]
    if set(grids) - set(GRIDS):
        raise RgbtrackError(f"grids: choose among {', '.join(map(str, GRIDS))}, got {args['grids']}")
    _, (data,) = make_sequence_sets("new_pool", args["bundle"], Path(args["data"]), n=int(args["n"]))
    seq_dirs = sorted((data.path / GEN_PATHS["sequences"]).iterdir())[: int(args["n"])]
    frames = first_frames(seq_dirs)
    print(f"{len(frames)} first frames of {data.header}; {torch.get_num_threads()} torch threads, "
          f"CPU {torch.backends.cpu.get_cpu_capability()}")
    print("batch  grid  hypotheses  register s  ADD-S mm  within 0.1d  rot deg (median)")
    rows = {}

    def row(batch: int, grid: int) -> dict:
        if (batch, grid) not in rows:
            views, inplane = GRIDS[grid]
            cfg = compose("track", [f"seq={seq_dirs[0]}", f"bundle={args['bundle']}", "out=unused",
                                    f"batch_size={batch}", f"register.views={views}",
                                    f"register.inplane={inplane}", *overrides])
            est = build_estimator(cfg, open_input(seq_dirs[0], units="m"))
            reg = registrar(cfg, est)
            r = rows[batch, grid] = run_setting(reg, frames, est.objects[0])
            print(f"{batch:5d} {grid:5d} {r['hypotheses']:11d} {r['s']:11.2f} {r['adds_mm']:9.1f} "
                  f"{r['within']:12.2f} {r['rot_deg']:9.1f}  ({est.refiner.precision})", flush=True)
        return rows[batch, grid]

    batches = [int(b) for b in args["batches"].split(",")]
    for b in batches:
        row(b, 252)
    fastest = min(batches, key=lambda b: rows[b, 252]["s"])
    for g in grids:
        row(fastest, g)
    default = int(compose("track", ["seq=x", "bundle=x", "out=x"]).batch_size)
    print(f"register_s {row(default, 252)['s']:.2f}")


if __name__ == "__main__":
    with main_guard("bench_register"):
        main(sys.argv[1:])
