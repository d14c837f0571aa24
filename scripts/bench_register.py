"""Registration's accuracy and seconds on held-out first frames, per search method and evaluation set.

    python scripts/bench_register.py [bundle=FILE] [data=data/box_sequences] [object_set=box] [n=20]
        [sets=new_pool,other_renderer] [methods=templates,area_search,binary_search] [threads=N]
        [KEY=VALUE track overrides ...]

The first frame (image, K, first mask) of each of the first ``n`` sequences of each held-out set
(``rgbtrack.eval.heldout``: seed pools the bundle was not trained on, made under ``data`` with gen_data when
missing) is registered as ``python -m rgbtrack.track`` registers it (``Tracker.register``: the search, then
the feature and contour steps). The sequences hold fast motion, full occlusions and the object leaving the
frame; their first frames are what a tracker starts from. The ground truth scores the result only. The
template bank is built (or read from its cache) before the timing; one untimed registration warms up each
method. Per method and set: median seconds, the fraction within 0.1 of the diameter (ADD-S), the fraction
within 15 deg of rotation up to symmetry, the oracle (the fraction where any refined hypothesis the search
chose from is within 15 deg) and the median rotation error. ``mode=paper`` is ``methods=binary_search``.
Last line: ``register_s X`` (the default method's median over all frames).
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
from rgbtrack.errors import main_guard
from rgbtrack.eval.heldout import make_sequence_sets
from rgbtrack.geometry.pose_error import adds
from rgbtrack.infer.build import build_estimator, build_tracker
from rgbtrack.infer.sources import open_input
from rgbtrack.train.perturb import symmetric_rotation_error


def frame_zero(seq_dir: Path):
    """(the sequence's input, its first frame, ground-truth T_cam_obj (4, 4) of the user mesh)."""
    inp = open_input(seq_dir, units="m")
    return inp, inp.rgb(0), DemoSequence(seq_dir).gt_pose(0)


def run_method(cfg, seq_dirs: list[Path], method: str) -> dict:
    """Registers every first frame with ``register.method=method``; -> per-frame errors and seconds."""
    inp = open_input(seq_dirs[0], units="m")
    est = build_estimator(cfg, inp.objects)
    obj = est.objects[0]
    pts = obj.model_points()
    cfg.register.method = method
    frames = [frame_zero(sd) for sd in seq_dirs]
    t = time.perf_counter()
    est.contour_model(0, cfg.register.bank_views, cfg.register.bank_points)
    bank_s = time.perf_counter() - t
    secs, errs, rots, oracle = [], [], [], []
    for i, (seq, rgb, gt) in enumerate([frames[0], *frames]):
        tracker = build_tracker(cfg, est, seq.K, rgb.shape[:2])
        t = time.perf_counter()
        res = tracker.register(rgb, seq.first_mask)
        dt = time.perf_counter() - t
        if i == 0:
            continue  # the warm-up
        T, G = obj.to_centred(res.T_cam_obj), obj.to_centred(gt)
        secs.append(dt)
        errs.append(adds(T[:3, :3], T[:3, 3], G[:3, :3], G[:3, 3], pts) / obj.diameter)
        rots.append(np.rad2deg(symmetric_rotation_error(T[None, :3, :3], G[:3, :3], obj.symmetries)[0]))
        pool = tracker.last_registration.pool
        if pool is not None:
            oracle.append(np.rad2deg(symmetric_rotation_error(pool[:, :3, :3], G[:3, :3], obj.symmetries)).min())
    return {"s": np.array(secs), "adds": np.array(errs), "rot": np.array(rots), "oracle": np.array(oracle),
            "bank_s": bank_s}


def main(argv: list[str]) -> None:
    args, overrides = split_keys(argv, {"bundle": str(SHIPPED_BUNDLE), "data": "data/box_sequences", "n": "20",
                                        "sets": "new_pool,other_renderer", "object_set": "box",
                                        "methods": "templates,area_search,binary_search", "threads": ""})
    if args["threads"]:
        torch.set_num_threads(int(args["threads"]))
    n = int(args["n"])
    _, sets = make_sequence_sets(args["sets"], args["bundle"], Path(args["data"]), n=n,
                                 object_set=args["object_set"])
    print(f"first frames of {n} sequences per set; {torch.get_num_threads()} torch threads, "
          f"CPU {torch.backends.cpu.get_cpu_capability()}; bundle {args['bundle']}")
    print("method         set              frames  register s  within 0.1d  within 15 deg  oracle 15 deg  "
          "rot deg (median)")
    default = str(compose("track", ["seq=x", "bundle=x", "out=x"]).register.method)
    all_s = {}
    for method in args["methods"].split(","):
        for data in sets:
            seq_dirs = sorted(p for p in (data.path / GEN_PATHS["sequences"]).iterdir()
                              if not p.name.startswith("."))[:n]
            cfg = compose("track", [f"seq={seq_dirs[0]}", f"bundle={args['bundle']}", "out=unused", *overrides])
            r = run_method(cfg, seq_dirs, method)
            all_s.setdefault(method, []).extend(r["s"])
            oracle = f"{np.mean(r['oracle'] < 15):14.2f}" if len(r["oracle"]) else f"{'-':>14s}"
            print(f"{method:14s} {data.key:16s} {len(r['s']):6d} {np.median(r['s']):11.2f} "
                  f"{np.mean(r['adds'] < 0.1):12.2f} {np.mean(r['rot'] < 15):14.2f} {oracle} "
                  f"{np.median(r['rot']):9.1f}   (bank {r['bank_s']:.1f} s)", flush=True)
    if default in all_s:
        print(f"register_s {np.median(all_s[default]):.2f}")


if __name__ == "__main__":
    with main_guard("bench_register"):
        main(sys.argv[1:])
