"""Tracking results on gen_data sequences of the box: ADD-S AUC and frames to recover after the occlusion,
for RGBTrack mode, "last depth", "no recovery", "+ depth" and RGBTrack with untrained weights, in one run.

    python scripts/track_results.py [bundle=FILE] [data=DIR] [n=2] [modes=rgbtrack,...] [out=FILE.json]
        [track config overrides, e.g. track.recovery_iterations=1]

data holds gen_data's sequence output (made with n sequences if missing: object_set=box, mode=sequence).
Ground truth (annotated_poses/, and the BOP copy's visibility and masks) is read here for evaluation
only; the tracker sees frames, K, mesh, bundle and the first-frame mask. "recover" counts the frames from
the object's return after its full occlusion until ADD-S is back under 0.1 x diameter (None: never).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from rgbtrack.cli import SHIPPED_BUNDLE, compose, split_keys
from rgbtrack.data.bop import BopDataset
from rgbtrack.data.layouts import GEN_PATHS, GEN_SPLIT, TrackOutput
from rgbtrack.eval.metrics import mask_iou
from rgbtrack.eval.sequences import find_gt, sequence_errors, sequence_summary
from rgbtrack.infer.pipeline import MODES, build_estimator, build_tracker, run_sequence
from rgbtrack.infer.sources import open_input

RUNS = {"rgbtrack": ("rgbtrack", False), "last_depth": ("last_depth", False), "no_recovery": ("no_recovery", False),
        "depth": ("depth", False), "untrained": ("rgbtrack", True)}


def evaluate(gt, pred_dir: Path, masks: list, ds: BopDataset, scene_id: int, obj) -> dict:
    """rgbtrack.eval's numbers for one tracker output, plus the 2D tracker's mask IoU on visible frames."""
    e = sequence_errors(gt, pred_dir, obj)
    summ = sequence_summary(e)
    rec = summ.get("recover_frames") or [None]
    out = {"adds_auc": summ["adds_auc"], "recall": summ["recall"], "mean_adds_mm": 1000 * float(e.adds.mean()),
           "recover_frames": rec[0]}
    if masks and masks[0] is not None:
        im_ids = ds.im_ids(scene_id)
        out["mask_iou"] = float(np.mean([mask_iou(m, ds.read_frame(scene_id, im_ids[i]).masks_visib[0])
                                         for i, m in enumerate(masks) if e.visib[i] > 0 and m is not None]))
    return out


def main(argv):
    # The script's keys; the rest are track config overrides (e.g. track.recovery_iterations=1).
    args, overrides = split_keys(argv, {"bundle": str(SHIPPED_BUNDLE), "data": "data/box_sequences", "n": "2",
                                        "modes": ",".join(RUNS), "out": ""})
    data = Path(args["data"])
    if not (data / GEN_PATHS["sequences"]).is_dir():
        subprocess.run([sys.executable, "-m", "rgbtrack.gen_data", f"n={args['n']}", "mode=sequence",
                        "object_set=box", f"out={data}", "progress=false"], check=True)
    seq_dirs = sorted((data / GEN_PATHS["sequences"]).iterdir())[: int(args["n"])]
    ds = BopDataset(data, GEN_SPLIT["sequence"])
    gts = find_gt(data)
    results = {}
    est_cache = {}
    for name in args["modes"].split(","):
        mode, untrained = RUNS[name]
        per_seq = []
        for sd in seq_dirs:
            cfg = compose("track", [f"seq={sd}", f"bundle={args['bundle']}", f"out={data}/tracks/{name}/{sd.name}",
                                    f"untrained={untrained}", "units=m", "progress=false", *overrides])
            inp = open_input(sd, units="m")
            if untrained not in est_cache:
                est_cache[untrained] = build_estimator(cfg, inp)
            est = est_cache[untrained]
            masks = []

            def collect(i, res, tracker, masks=masks):
                masks.append(tracker.last_mask)

            # overwrite: a rerun of the script tracks into the same folders again
            out = TrackOutput.create(Path(cfg.out), overwrite=True)
            summary = run_sequence(build_tracker(cfg, inp, est, mode), inp, out, MODES[mode]["depth"],
                                   progress=False, on_frame=collect)
            r = evaluate(gts[sd.name], Path(cfg.out), masks, ds, int(sd.name), est.objects[0])
            r.update({"fps": summary["fps"], "register_s": summary["register_s"]})
            per_seq.append(r)
            print(name, sd.name, json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()}),
                  flush=True)
        results[name] = per_seq
    print("\nmode          ADD-S AUC  recall  mean ADD-S mm  recover frames  mask IoU  fps   register s")
    for name, rs in results.items():
        rec = [r["recover_frames"] for r in rs]
        iou = [r["mask_iou"] for r in rs if "mask_iou" in r]
        print(f"{name:13s} {np.mean([r['adds_auc'] for r in rs]):9.3f} {np.mean([r['recall'] for r in rs]):7.2f} "
              f"{np.mean([r['mean_adds_mm'] for r in rs]):14.1f}  {str(rec):14s} "
              f"{(f'{np.mean(iou):.2f}' if iou else '-'):>8s} {np.mean([r['fps'] for r in rs]):5.1f} "
              f"{np.mean([r['register_s'] for r in rs]):6.2f}")
    if args["out"]:
        Path(args["out"]).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
