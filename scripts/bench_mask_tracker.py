"""The colour mask tracker on gen_data sequences, scored against the ground-truth visible masks.

For each sequence (the tracker sees its frames and first-frame mask only; the BOP ground truth beside them is
read here for scoring only): mean IoU over visible frames (ground truth >= 40 px), recall of "object seen"
(returned mask >= 40 px) on those frames, false positives (mask >= 40 px) on fully occluded frames (ground
truth 0 px), and ms per step on one OpenCV thread. Last line per set: ``iou X ms Y``.

    python scripts/bench_mask_tracker.py seqs=DIR [prior=none|amodal] [shift=PX] [threads=1] [verbose=0]
        [ColorMaskTracker arguments: color_space=hsv bins=32,16,8 threshold=0.45 ...]
    python scripts/bench_mask_tracker.py sets=new_pool,other_renderer [bundle=FILE] [data=data/box_sequences]
        [n=2] [other_renderer=GROUP] [scene=GROUP] [object_set=box] [...]

``seqs=DIR`` scores the sequences of a gen_data ``mode=sequence`` folder; ``sets=`` makes (or finds) the
held-out sets the tracking results use (``rgbtrack.eval.heldout``: a new seed pool of ``bundle``'s training
data, and the same scenes drawn by the other renderer). ``prior=amodal`` passes the ground-truth amodal mask
(what a perfect pose tracker would render), moved by ``shift`` px to the right (a drifted pose), as the search
prior. ``verbose=1`` prints every frame.
"""

from __future__ import annotations

import inspect
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from rgbtrack.cli import SHIPPED_BUNDLE
from rgbtrack.data.bop import BopDataset, scene_dir
from rgbtrack.data.demo_layout import DemoSequence
from rgbtrack.data.layouts import BOP_PATHS, GEN_PATHS, GEN_SPLIT
from rgbtrack.errors import main_guard
from rgbtrack.eval.heldout import make_sequence_sets
from rgbtrack.eval.metrics import mask_iou
from rgbtrack.infer.mask_tracker import ColorMaskTracker

SEEN_PX = 40


def _args(argv: list[str]) -> tuple[dict, dict]:
    """key=value arguments -> (script settings, ColorMaskTracker keyword arguments)."""
    args = {"seqs": None, "sets": None, "bundle": str(SHIPPED_BUNDLE), "data": "data/box_sequences", "n": "2",
            "other_renderer": "", "scene": "", "object_set": "box", "prior": "none", "shift": "0", "threads": "1",
            "verbose": "0"}
    kwargs = {}
    params = inspect.signature(ColorMaskTracker).parameters
    for a in argv:
        k, _, v = a.partition("=")
        if k in params:
            default = params[k].default
            kwargs[k] = tuple(type(default[0])(x) for x in v.split(",")) if isinstance(default, tuple) \
                else type(default)(v)
        elif k in args:
            args[k] = v
        else:
            raise SystemExit(f"unknown argument {k!r}\n{__doc__}")
    if (args["seqs"] is None) == (args["sets"] is None) or args["prior"] not in ("none", "amodal"):
        raise SystemExit(__doc__)
    return args, kwargs


def _gt_mask(sdir: Path, key: str, im_id: int) -> np.ndarray:
    return cv2.imread(str(sdir / BOP_PATHS[key].format(im_id=im_id, gt_id=0)), cv2.IMREAD_GRAYSCALE) > 0


def run_sequence(seq: DemoSequence, gt_dir: Path, kwargs: dict, prior: str, shift: int, verbose: bool) -> dict:
    tracker = ColorMaskTracker(**kwargs)
    tracker.init(seq.rgb(0), seq.mask(0))
    ious, seen, fp, occluded, times = [], [], 0, 0, []
    for i in range(1, len(seq)):
        rgb = seq.rgb(i)
        p = ndimage.shift(_gt_mask(gt_dir, "mask", i), (0, shift), order=0, cval=False) if prior == "amodal" \
            else None
        t0 = time.perf_counter()
        mask = tracker.step(rgb, p)
        times.append(time.perf_counter() - t0)
        gt = _gt_mask(gt_dir, "mask_visib", i)
        n_gt, n = int(gt.sum()), int(mask.sum())
        if n_gt >= SEEN_PX:
            ious.append(mask_iou(mask, gt))
            seen.append(n >= SEEN_PX)
        elif n_gt == 0:
            occluded += 1
            fp += n >= SEEN_PX
        if verbose:
            print(f"  frame {i:3d}  gt {n_gt:6d} px  mask {n:6d} px  iou {mask_iou(mask, gt):.3f}")
    return {"iou": float(np.mean(ious)), "seen": float(np.mean(seen)), "visible": len(ious), "fp": fp,
            "occluded": occluded, "ms": 1000 * float(np.mean(times))}


def score_folder(root: Path, args: dict, kwargs: dict, n: int | None = None) -> None:
    """Prints each sequence's scores of the gen_data sequence folder ``root`` (its first ``n``), then the means."""
    results = []
    split = GEN_SPLIT["sequence"]
    for scene_id in BopDataset(root, split=split).scene_ids()[:n]:
        seq = DemoSequence(root / GEN_PATHS["sequence"].format(scene_id=scene_id))
        r = run_sequence(seq, scene_dir(root, split, scene_id), kwargs, args["prior"], int(args["shift"]),
                         args["verbose"] == "1")
        results.append(r)
        print(f"{scene_id:06d}  iou {r['iou']:.3f}  seen {r['seen']:.3f} of {r['visible']} visible  "
              f"fp {r['fp']}/{r['occluded']} occluded  ms {r['ms']:.2f}")
    print(f"iou {np.mean([r['iou'] for r in results]):.3f} ms {np.mean([r['ms'] for r in results]):.2f}")


def main(argv: list[str]) -> None:
    args, kwargs = _args(argv)
    cv2.setNumThreads(int(args["threads"]))
    if args["seqs"] is not None:
        score_folder(Path(args["seqs"]), args, kwargs)
        return
    _, made = make_sequence_sets(args["sets"], args["bundle"], Path(args["data"]), n=int(args["n"]),
                                 other_renderer=args["other_renderer"], scene=args["scene"],
                                 object_set=args["object_set"])
    for d in made:
        print(f"{d.header}: {d.path}")
        score_folder(d.path, args, kwargs, int(args["n"]))


if __name__ == "__main__":
    with main_guard("bench_mask_tracker"):
        main(sys.argv[1:])
