"""Tracking results on gen_data sequences of the box: ADD-S and ADD AUC and frames to recover after the
occlusion, for the paper's method as written (the baseline row), each addition on top of it ("+X", one row
each, in order), the default, no recovery and untrained weights (``RUNS``), in one run, on the three sets of
the held-out protocol (rgbtrack.eval.heldout.EVAL_SETS): **same pool** (the bundle's training seed, to show
the gap), **new pool** (another seed, same renderer), **other renderer** (another seed, rendered by pyrender
with MSAA and shadows).

    python scripts/track_results.py [bundle=FILE] [data=DIR] [n=2] [start=0] [modes=rgbtrack,...] [out=FILE.json]
        [sets=same_pool,new_pool,other_renderer] [other_renderer=pyrender_hq] [scene=GROUP] [object_set=box]
        [track config overrides, e.g. track.recovery_iterations=1]

data is the root of the sets' gen_data sequence folders (DATA/KEY_seedS_RENDERER, made with start + n sequences
if missing, mode=sequence, the seeds from the bundle's training pool); sequences start .. start + n - 1 are
tracked (start=6 n=6: six scenes that the first six's tuning never saw). Ground truth (annotated_poses/, and the BOP
copy's visibility and masks) is read here for evaluation only; the tracker sees frames, K, mesh, bundle and the
first-frame mask. "recover" counts the frames from the object's return after its full occlusion until ADD-S is
back under 0.1 x diameter (None: never).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from rgbtrack.cli import SHIPPED_BUNDLE, compose, split_keys
from rgbtrack.data.bop import BopDataset
from rgbtrack.data.layouts import GEN_PATHS, GEN_SPLIT, TrackOutput
from rgbtrack.errors import RgbtrackError, main_guard
from rgbtrack.eval.heldout import EVAL_SETS, make_sequence_sets, three_column_table
from rgbtrack.eval.sequences import find_gt, sequence_errors, sequence_summary
from rgbtrack.geometry.masks import mask_iou
from rgbtrack.infer.build import build_estimator
from rgbtrack.infer.pipeline import run_sequence
from rgbtrack.infer.session import Tracker
from rgbtrack.infer.sources import open_input

# The paper as written: Algorithm 1, the regression refiner every frame from the last pose, the colour
# 2D tracker, no contour or feature step, the paper's filter. Each "+" row adds one piece to the row above
# (registration from silhouette candidates first, so one row only pays Algorithm 1's minute a frame 0);
# "+contour" is the feature and contour steps with the contour energy as a loss test; "+on_demand" runs
# the refiner only when the contour step falls behind. "rgbtrack" is the default: the pieces up to
# "+contour" and the tracker's own additions (start from the prediction, mask-area depth, damped coasting,
# an anisotropic filter, rejected masks, a smaller mask whose contour fits read as occlusion);
# "symmetric_area" is the default with the paper's area test (the previous default).
PAPER = ["mode=paper", "contour.use=false", "features.use=false", "mask_tracker.kind=color"]
# name: (bundle: "regression" (the previous recipe's) or "" (the bundle= argument), untrained, overrides)
RUNS = {
    "paper": ("regression", False, PAPER),
    "+templates": ("regression", False, [*PAPER, "register.method=templates"]),
    "+segmenter": ("regression", False, [*PAPER[:-1], "register.method=templates"]),
    "+flow_refiner": ("", False, [*PAPER[:-1], "register.method=templates"]),
    "+contour": ("", False, ["mode=paper", "register.method=templates"]),
    "+on_demand": ("", False, ["mode=paper", "register.method=templates", "track.refiner=on_demand"]),
    "symmetric_area": ("", False, ["thresholds.occluded_area=false"]),
    "rgbtrack": ("", False, []),
    "no_recovery": ("", False, ["mode=no_recovery"]),
    "untrained": ("", True, []),
}
DEFAULT_RUNS = list(RUNS)
REGRESSION_BUNDLE = SHIPPED_BUNDLE.parent / "box_regression.pt"


def evaluate(gt, pred_dir: Path, masks: list, ds: BopDataset, scene_id: int, obj) -> dict:
    """rgbtrack.eval's numbers for one tracker output, plus the 2D tracker's mask IoU on visible frames."""
    e = sequence_errors(gt, pred_dir, obj)
    summ = sequence_summary(e)
    rec = summ.get("recover_frames") or [None]
    out = {"adds_auc": summ["adds_auc"], "add_auc": summ["add_auc"], "recall": summ["recall"],
           "mean_adds_mm": 1000 * float(e.adds.mean()),
           "recover_frames": rec[0]}
    if masks and masks[0] is not None:
        im_ids = ds.im_ids(scene_id)
        out["mask_iou"] = float(np.mean([mask_iou(m, ds.read_frame(scene_id, im_ids[i]).masks_visib[0])
                                         for i, m in enumerate(masks) if e.visib[i] > 0 and m is not None]))
    return out


def track_set(data: Path, seqs: slice, modes: list[str], bundle: str, overrides: list[str],
              est_cache: dict) -> dict:
    """{mode: [per-sequence results]} of the sequences ``seqs`` of one gen_data sequence folder."""
    seq_dirs = sorted((data / GEN_PATHS["sequences"]).iterdir())[seqs]
    ds = BopDataset(data, GEN_SPLIT["sequence"])
    gts = find_gt(data)
    results = {}
    for name in modes:
        which, untrained, run_overrides = RUNS[name]
        b = str(REGRESSION_BUNDLE) if which == "regression" else bundle
        per_seq = []
        for sd in seq_dirs:
            cfg = compose("track", [f"seq={sd}", f"bundle={b}", f"out={data}/tracks/{name}/{sd.name}",
                                    f"untrained={untrained}", "units=m", "progress=false", *run_overrides,
                                    *overrides])
            inp = open_input(sd, units="m")
            if (b, untrained) not in est_cache:
                est_cache[(b, untrained)] = build_estimator(cfg, inp.objects)
            est = est_cache[(b, untrained)]
            masks = []

            def collect(i, res, tracker, masks=masks):
                masks.append(tracker.last_mask)

            # overwrite: a rerun of the script tracks into the same folders again
            out = TrackOutput.create(Path(cfg.out), overwrite=True)
            summary = run_sequence(Tracker(cfg, est, inp.K), inp, out, progress=False, on_frame=collect)
            r = evaluate(gts[sd.name], Path(cfg.out), masks, ds, int(sd.name), est.objects[0])
            r.update({"fps": summary["fps"], "register_s": summary["register_s"]})
            per_seq.append(r)
            print(data.name, name, sd.name,
                  json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()}), flush=True)
        results[name] = per_seq
    return results


def print_modes(results: dict) -> None:
    print("mode               ADD-S AUC  ADD AUC  recall  mean ADD-S mm  recover frames  mask IoU  fps   register s")
    for name, rs in results.items():
        rec = [r["recover_frames"] for r in rs]
        iou = [r["mask_iou"] for r in rs if "mask_iou" in r]
        print(f"{name:18s} {np.mean([r['adds_auc'] for r in rs]):9.3f} {np.mean([r['add_auc'] for r in rs]):8.3f} "
              f"{np.mean([r['recall'] for r in rs]):7.2f} "
              f"{np.mean([r['mean_adds_mm'] for r in rs]):14.1f}  {str(rec):14s} "
              f"{(f'{np.mean(iou):.2f}' if iou else '-'):>8s} {np.mean([r['fps'] for r in rs]):5.1f} "
              f"{np.mean([r['register_s'] for r in rs]):6.2f}")


def main(argv):
    # The script's keys; the rest are track config overrides (e.g. track.recovery_iterations=1).
    args, overrides = split_keys(argv, {"bundle": str(SHIPPED_BUNDLE), "data": "data/box_sequences", "n": "2",
                                        "start": "0", "modes": ",".join(DEFAULT_RUNS), "out": "",
                                        "sets": ",".join(EVAL_SETS), "other_renderer": "", "scene": "",
                                        "object_set": "box"})
    modes = args["modes"].split(",")
    bad = [m for m in modes if m not in RUNS]
    if bad:
        raise RgbtrackError(f"modes: unknown {bad} (use {', '.join(RUNS)})")
    start, n = int(args["start"]), int(args["n"])
    if start < 0 or n < 1:
        raise RgbtrackError(f"start must be >= 0 and n >= 1, got start={start} n={n}")
    pool, made = make_sequence_sets(args["sets"], args["bundle"], Path(args["data"]), n=start + n,
                                    other_renderer=args["other_renderer"], scene=args["scene"],
                                    object_set=args["object_set"])
    est_cache = {}
    seqs = slice(start, start + n)
    results = {d.key: track_set(d.path, seqs, modes, args["bundle"], overrides, est_cache) for d in made}
    for d in made:
        print(f"\n{d.header}: {d.path}")
        print_modes(results[d.key])
    print(f"\nTraining pool: {pool.describe()} ({pool.source})")
    headers = {d.key: d.header for d in made}
    for metric, label in (("adds_auc", "ADD-S AUC"), ("add_auc", "ADD AUC"), ("recall", "recall")):
        rows = {name: {k: float(np.mean([r[metric] for r in results[k][name]])) for k in results} for name in modes}
        print(f"\n{three_column_table(rows, label, headers)}", end="")
    if args["out"]:
        doc = {"bundle": args["bundle"], "train_pool": pool.to_json(),
               "sets": {d.key: {"header": d.header, **d.to_json(), "modes": results[d.key]} for d in made}}
        Path(args["out"]).parent.mkdir(parents=True, exist_ok=True)
        Path(args["out"]).write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    with main_guard("track_results"):
        main(sys.argv[1:])
