"""A 2D mask tracker on gen_data sequences, scored against the ground-truth visible masks.

For each sequence (the tracker sees its frames and first-frame mask only; the BOP ground truth beside them is
read here for scoring only): mean IoU over visible frames (ground truth >= 40 px), recall of "object seen"
(returned mask >= 40 px) on those frames, false positives (mask >= 40 px) on fully occluded frames (ground
truth 0 px), the frames it takes to find the object again (IoU >= 0.5) after it reappears from 3 or more frames
unseen (``refind``: per event; 0 = on the frame it reappears), and ms per step. Last line per set:
``iou X ms Y``.

``kind=learned`` (the default where ``bundle`` holds a segmenter) runs the bundle's segmenter, ``kind=color`` the
colour tracker. ``losses=1`` also runs the pose tracker (the bundle's networks, this 2D tracker) and counts
false loss reports: frames where the loss tests fail a pose within 0.1 diameters (ADD-S) of the truth, over
the frames where the object is visible.

    python scripts/bench_mask_tracker.py seqs=DIR [kind=auto|learned|color] [bundle=FILE] [prior=none|amodal]
        [shift=PX] [threads=2] [losses=0] [verbose=0]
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
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from rgbtrack.cli import SHIPPED_BUNDLE, compose, split_keys
from rgbtrack.data.bop import BopDataset, scene_dir
from rgbtrack.data.demo_layout import DemoSequence
from rgbtrack.data.layouts import BOP_PATHS, GEN_PATHS, GEN_SPLIT, TrackOutput
from rgbtrack.data.objects import load_object
from rgbtrack.errors import main_guard
from rgbtrack.eval.heldout import make_sequence_sets
from rgbtrack.geometry.masks import mask_iou
from rgbtrack.geometry.pose_error import adds
from rgbtrack.infer.build import build_estimator
from rgbtrack.infer.mask_tracker import ColorMaskTracker, make_mask_tracker
from rgbtrack.infer.pipeline import run_sequence as track_sequence
from rgbtrack.infer.session import Tracker
from rgbtrack.infer.sources import open_input
from rgbtrack.models.bundle import load_bundle
from rgbtrack.models.segmenter import Segmenter

SEEN_PX = 40
REFIND_IOU = 0.5  # a reappeared object counts as found again from this IoU
UNSEEN_FRAMES = 3  # frames unseen before a reappearance counts as one


def _args(argv: list[str]) -> tuple[dict, dict]:
    """key=value arguments -> (script settings, ColorMaskTracker keyword arguments)."""
    args, rest = split_keys(argv, {"seqs": "", "sets": "", "bundle": str(SHIPPED_BUNDLE), "data": "data/box_sequences",
                                   "n": "2", "other_renderer": "", "scene": "", "object_set": "box", "prior": "none",
                                   "shift": "0", "threads": "2", "verbose": "0", "kind": "auto", "losses": "0"})
    kwargs = {}
    params = inspect.signature(ColorMaskTracker).parameters
    for a in rest:
        k, _, v = a.partition("=")
        if k not in params:
            raise SystemExit(f"unknown argument {k!r}\n{__doc__}")
        default = params[k].default
        kwargs[k] = tuple(type(default[0])(x) for x in v.split(",")) if isinstance(default, tuple) \
            else type(default)(v)
    if bool(args["seqs"]) == bool(args["sets"]) or args["prior"] not in ("none", "amodal"):
        raise SystemExit(__doc__)
    return args, kwargs


def _gt_mask(sdir: Path, key: str, im_id: int) -> np.ndarray:
    return cv2.imread(str(sdir / BOP_PATHS[key].format(im_id=im_id, gt_id=0)), cv2.IMREAD_GRAYSCALE) > 0


def run_sequence(seq: DemoSequence, gt_dir: Path, make_tracker, prior: str, shift: int, verbose: bool) -> dict:
    tracker = make_tracker(load_object(seq.mesh_path, units="m"))
    tracker.init(seq.rgb(0), seq.mask(0))
    ious, seen, fp, occluded, times = [], [], 0, 0, []
    refind, unseen, waiting = [], 0, None  # frames to find it again per reappearance; frames unseen; frames since
    for i in range(1, len(seq)):
        rgb = seq.rgb(i)
        p = ndimage.shift(_gt_mask(gt_dir, "mask", i), (0, shift), order=0, cval=False) if prior == "amodal" \
            else None
        t0 = time.perf_counter()
        mask = tracker.step(rgb, p)
        times.append(time.perf_counter() - t0)
        gt = _gt_mask(gt_dir, "mask_visib", i)
        n_gt, n = int(gt.sum()), int(mask.sum())
        if n_gt >= SEEN_PX and unseen >= UNSEEN_FRAMES:
            waiting = 0
        unseen = 0 if n_gt >= SEEN_PX else unseen + 1
        if waiting is not None and n_gt >= SEEN_PX:
            if mask_iou(mask, gt) >= REFIND_IOU:
                refind.append(waiting)
                waiting = None
            else:
                waiting += 1
        if n_gt >= SEEN_PX:
            ious.append(mask_iou(mask, gt))
            seen.append(n >= SEEN_PX)
        elif n_gt == 0:
            occluded += 1
            fp += n >= SEEN_PX
        if verbose:
            print(f"  frame {i:3d}  gt {n_gt:6d} px  mask {n:6d} px  iou {mask_iou(mask, gt):.3f}")
    if waiting is not None:
        refind.append(None)  # never found again
    return {"iou": float(np.mean(ious)), "seen": float(np.mean(seen)), "visible": len(ious), "fp": fp,
            "occluded": occluded, "ms": 1000 * float(np.mean(times)), "refind": refind}


def false_losses(seq_dir: Path, gt_dir: Path, args: dict) -> tuple[int, int, int, int]:
    """The pose tracker on one sequence: (frames whose loss tests fail a pose within 0.1 d, visible frames,
    visible frames whose loss tests failed, visible frames whose judged pose was within 0.1 d)."""
    cfg = compose("track", [f"seq={seq_dir}", f"bundle={args['bundle']}", "out=unused", "units=m", "progress=false",
                            f"mask_tracker.kind={args['kind']}"])
    inp = open_input(seq_dir, units="m")
    tracker = Tracker(cfg, build_estimator(cfg, inp.objects), inp.K)
    seq = DemoSequence(seq_dir)
    model = tracker.est.objects[0]
    pts = model.model_points()
    d = model.diameter
    counts = [0, 0, 0, 0]

    def on_frame(i, res, tr):
        if i == 0 or _gt_mask(gt_dir, "mask_visib", i).sum() < SEEN_PX:
            return
        counts[1] += 1
        failed = res.check is not None and not res.check.ok
        counts[2] += failed
        if res.refined is not None:
            T_gt, T = seq.gt_pose(i) @ tr.model.T_centred_user, res.refined @ tr.model.T_centred_user
            good = adds(T[:3, :3], T[:3, 3], T_gt[:3, :3], T_gt[:3, 3], pts) < 0.1 * d
            counts[3] += good
            counts[0] += good and failed

    with tempfile.TemporaryDirectory() as tmp:
        track_sequence(tracker, inp, TrackOutput.create(Path(tmp) / "out"), progress=False, on_frame=on_frame)
    return tuple(counts)


def score_folder(root: Path, args: dict, make_tracker, n: int | None = None) -> None:
    """Prints each sequence's scores of the gen_data sequence folder ``root`` (its first ``n``), then the means."""
    results, refind, losses = [], [], np.zeros(4, int)
    split = GEN_SPLIT["sequence"]
    for scene_id in BopDataset(root, split=split).scene_ids()[:n]:
        seq_dir = root / GEN_PATHS["sequence"].format(scene_id=scene_id)
        gt_dir = scene_dir(root, split, scene_id)
        r = run_sequence(DemoSequence(seq_dir), gt_dir, make_tracker, args["prior"], int(args["shift"]),
                         args["verbose"] == "1")
        results.append(r)
        refind += r["refind"]
        extra = ""
        if args["losses"] == "1":
            c = false_losses(seq_dir, gt_dir, args)
            losses += c
            extra = f"  false losses {c[0]}/{c[1]} (losses {c[2]}, poses within 0.1 d {c[3]})"
        print(f"{scene_id:06d}  iou {r['iou']:.3f}  seen {r['seen']:.3f} of {r['visible']} visible  "
              f"fp {r['fp']}/{r['occluded']} occluded  refind {r['refind']}  ms {r['ms']:.2f}{extra}")
    found = [x for x in refind if x is not None]
    line = (f"reappearances {len(refind)}: found again within 2 frames {sum(x <= 2 for x in found)}, "
            f"never {len(refind) - len(found)}")
    if args["losses"] == "1":
        line += (f"; false loss reports {losses[0]}/{losses[1]} visible frames ({losses[0] / max(losses[1], 1):.1%}; "
                 f"losses {losses[2]}, poses within 0.1 d {losses[3]})")
    print(line)
    print(f"iou {np.mean([r['iou'] for r in results]):.3f} ms {np.mean([r['ms'] for r in results]):.2f}")


def kind_of(make) -> str:
    """The tracker class a factory makes for the shipped box (what the header line reports)."""
    from rgbtrack.cli import builtin_object

    return type(make(load_object(builtin_object("box"), units="m"))).__name__


def tracker_factory(args: dict, kwargs: dict):
    """What makes a fresh 2D tracker for each sequence: the colour tracker with ``kwargs``, or the bundle's
    segmenter (kind learned, or auto with a bundle that holds one)."""
    kind = args["kind"]
    if kind == "color" or kwargs:
        return lambda obj: ColorMaskTracker(**kwargs)
    entries = load_bundle(args["bundle"])
    seg = Segmenter(entries["segmenter"].build(), entries["segmenter"].inputs) if "segmenter" in entries else None
    return lambda obj: make_mask_tracker(kind, segmenter=seg, object_name=obj.name, diameter=obj.diameter,
                                         bundle=args["bundle"])


def main(argv: list[str]) -> None:
    args, kwargs = _args(argv)
    cv2.setNumThreads(int(args["threads"]))
    import torch

    torch.set_num_threads(int(args["threads"]))
    make = tracker_factory(args, kwargs)
    print(f"2D tracker: {kind_of(make)}, {args['threads']} threads, "
          f"CPU {torch.backends.cpu.get_cpu_capability()}")
    if args["seqs"]:
        score_folder(Path(args["seqs"]), args, make)
        return
    _, made = make_sequence_sets(args["sets"], args["bundle"], Path(args["data"]), n=int(args["n"]),
                                 other_renderer=args["other_renderer"], scene=args["scene"],
                                 object_set=args["object_set"])
    for d in made:
        print(f"{d.header}: {d.path}")
        score_folder(d.path, args, make, int(args["n"]))


if __name__ == "__main__":
    with main_guard("bench_mask_tracker"):
        main(sys.argv[1:])
