"""Tracking results against ground truth: finding pairs of folders, per-frame errors, per-sequence summaries.

Layouts read (``SEQ`` a sequence name, ``METHOD`` a tracker variant)::

    pred/ob_in_cam/%06d.txt              one tracker output folder (``python -m rgbtrack.track out=``)
    pred/SEQ/ob_in_cam/%06d.txt          one method, several sequences
    pred/METHOD/SEQ/ob_in_cam/%06d.txt   several methods
    pred/.../track_log.csv, scale.json   optional: tracker states per frame, scale recovery result

    gt/annotated_poses/%06d.txt, gt/mesh/*.obj   one sequence (demo / YCBInEOAT layout, rgb/ optional)
    gt/SEQ/...                                   a folder of sequences
    gt/sequences/SEQ/... + gt/test/SEQ/          gen_data's sequence output: the BOP copy beside it gives
                                                 the object's visibility per frame (full occlusions)

Layouts are ``rgbtrack.data.layouts``'. A predicted frame is ``ob_in_cam/{stem}.txt`` named after the
rgb frame's stem (what rgbtrack and FoundationPose's demo writer both write); ground truth and
predictions are T_cam_obj in metres in the user's mesh frame, so the model points are the object's
seeded area-uniform surface sample in that frame (``ObjectModel.model_points_user``; not the vertices,
which undersample low-poly CAD models). A missing, malformed or non-finite predicted pose is a failed
frame (every error +inf), and a sequence of gt that a method has no output for is all failed frames (with
a warning).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rgbtrack.data.bop import BopDataset
from rgbtrack.data.layouts import (
    BOP_TEST_SPLIT,
    DEMO_PATHS,
    GEN_PATHS,
    TRACK_PATHS,
    ScaleRecord,
    TrackOutput,
    image_files,
    read_pose,
)
from rgbtrack.data.objects import ObjectModel, load_object
from rgbtrack.errors import RgbtrackError
from rgbtrack.eval import metrics
from rgbtrack.geometry import pose_error
from rgbtrack.geometry.masks import true_runs

log = logging.getLogger(__name__)

PRED_POSES = TRACK_PATHS["pose_dir"]
RECALL_FRACTION = 0.1  # recall: ADD-S < 0.1 x diameter
AUC_MAX_M = 0.1  # AUC thresholds 0..0.1 m
FULL_OCCLUSION_MIN_FRAMES = 5  # a full occlusion keeps the visible fraction at 0 for >= 5 frames


class EvalError(RgbtrackError):
    """Folders that do not fit together; the one-line message names the path."""


@dataclass(frozen=True)
class GtSequence:
    """One ground-truth sequence.

    Attributes:
        name: the sequence name (its folder name).
        seq_dir: the demo-layout folder.
        stems: (N,) file stems of its frames in order (rgb/ frames, else the annotated poses).
        bop: (BOP root, scene id) of its copy in gen_data's BOP split, or None.
    """

    name: str
    seq_dir: Path
    stems: tuple[str, ...]
    bop: tuple[Path, int] | None = None

    def gt_path(self, i: int) -> Path:
        return self.seq_dir / DEMO_PATHS["pose"].format(stem=self.stems[i])

    def mesh_path(self) -> Path:
        """The single .obj of mesh/; EvalError naming the folder when there is none or several."""
        mesh_dir = self.seq_dir / DEMO_PATHS["mesh_dir"]
        objs = sorted(mesh_dir.glob("*.obj")) if mesh_dir.is_dir() else []
        if len(objs) != 1:
            raise EvalError(f"{mesh_dir}: expected one .obj mesh, found {len(objs)} (or pass mesh=FILE)")
        return objs[0]


def _frame_stems(seq_dir: Path) -> tuple[str, ...]:
    stems = [p.stem for p in image_files(seq_dir / DEMO_PATHS["rgb_dir"])]
    if stems:
        return tuple(stems)
    return tuple(sorted(p.stem for p in (seq_dir / DEMO_PATHS["pose_dir"]).glob("*.txt")))


def _is_sequence(path: Path) -> bool:
    return (path / DEMO_PATHS["pose_dir"]).is_dir()


def find_gt(gt: str | os.PathLike) -> dict[str, GtSequence]:
    """The ground-truth sequences under ``gt`` (one sequence, a folder of them, or gen_data's output root).

    Returns:
        {name: GtSequence}, sorted by name.
    Raises:
        EvalError: no such folder, or no sequence with annotated_poses/ in it.
    """
    gt = Path(gt)
    if not gt.is_dir():
        raise EvalError(f"{gt}: gt folder not found")
    if _is_sequence(gt):
        seq_root, dirs = gt.parent, [gt]
    else:
        gen = gt / GEN_PATHS["sequences"]
        seq_root = gen if gen.is_dir() else gt
        dirs = sorted(p for p in seq_root.iterdir() if p.is_dir() and _is_sequence(p))
    if not dirs:
        raise EvalError(f"{gt}: no sequence in gt (expected SEQ/{DEMO_PATHS['pose_dir']}/ or "
                        f"{GEN_PATHS['sequences']}/SEQ/...)")
    is_gen = seq_root.name == GEN_PATHS["sequences"] and (seq_root.parent / BOP_TEST_SPLIT).is_dir()
    bop_root = seq_root.parent if is_gen else None
    out = {}
    for d in dirs:
        stems = _frame_stems(d)
        if not stems:
            raise EvalError(f"{d}: no frames (rgb/ or annotated_poses/*.txt)")
        bop = None
        if bop_root is not None and d.name.isdigit() and (bop_root / BOP_TEST_SPLIT / d.name).is_dir():
            bop = (bop_root, int(d.name))
        out[d.name] = GtSequence(d.name, d, stems, bop)
    return out


def find_methods(pred: str | os.PathLike, gt_names: Iterable[str],
                 exclude: Iterable[str | os.PathLike] = ()) -> dict[str, dict[str, Path]]:
    """The tracker output folders under ``pred``, per method and sequence.

    ``pred`` is one tracker output folder (holds ob_in_cam/), a folder of them named after the sequences
    (one method, named after ``pred``), or a folder of such folders (one per method). Folders in
    ``exclude`` (e.g. the evaluation's own output) and plain files are skipped.

    Returns:
        {method: {sequence: tracker output folder}}, sorted by name.
    Raises:
        EvalError: naming the folder that is missing, has no ob_in_cam/, or names no sequence of gt.
    """
    pred = Path(pred)
    names = sorted(gt_names)
    if not pred.is_dir():
        raise EvalError(f"{pred}: pred folder not found")
    skip = {Path(p).resolve() for p in exclude}
    have = ", ".join(names) if len(names) <= 8 else f"{', '.join(names[:8])}, ..."
    if (pred / PRED_POSES).is_dir():
        if len(names) == 1:
            seq = names[0]
        elif pred.name in names:
            seq = pred.name
        else:
            raise EvalError(f"{pred}: one tracker output, but gt has several sequences and none named "
                            f"{pred.name!r} (gt: {have})")
        method = pred.parent.name if pred.name == seq and pred.parent.name else pred.name
        return {method: {seq: pred}}
    children = sorted(p for p in pred.iterdir() if p.is_dir() and p.resolve() not in skip)
    if any(c.name in names for c in children):
        return {pred.name: _method_sequences(pred, children, names, have)}
    methods = {}
    for c in children:
        if (c / PRED_POSES).is_dir():
            raise EvalError(f"{c}: a tracker output, but gt has no sequence {c.name!r} (gt: {have})")
        seqs = sorted(p for p in c.iterdir() if p.is_dir() and p.resolve() not in skip)
        if not any(s.name in names for s in seqs):
            inside = ", ".join(s.name for s in seqs[:8]) or "no folders"
            raise EvalError(f"{c}: neither a sequence of gt nor a method folder holding them (it has {inside}; "
                            f"gt: {have})")
        methods[c.name] = _method_sequences(c, seqs, names, have)
    if not methods:
        raise EvalError(f"{pred}: no tracker output in pred (expected {PRED_POSES}/, SEQ/{PRED_POSES}/ or "
                        f"METHOD/SEQ/{PRED_POSES}/)")
    return methods


def _method_sequences(folder: Path, seq_dirs: list[Path], names: list[str], have: str) -> dict[str, Path]:
    out = {}
    for s in seq_dirs:
        if s.name not in names:
            raise EvalError(f"{s}: no sequence {s.name!r} in gt (gt: {have})")
        if not (s / PRED_POSES).is_dir():
            raise EvalError(f"{s}: no {PRED_POSES}/ folder (a tracker output holds {PRED_POSES}/%06d.txt)")
        out[s.name] = s
    return out


@dataclass
class SequenceErrors:
    """Per-frame errors of one method on one sequence (N frames with ground truth).

    Attributes:
        method, sequence: names.
        frames: (N,) int frame indices (position in the sequence).
        add, adds: (N,) ADD / ADD-S in metres, +inf where there is no usable predicted pose.
        t_err: (N,) translation error in metres, +inf without a pose.
        r_err: (N,) rotation error in degrees, +inf without a pose.
        diameter: object diameter in metres.
        visib: (N,) visible fraction from the BOP copy, or None without one.
        states: (N,) tracker states from track_log.csv, or None without a log.
        scale: the scale.json result, or None.
        pred_dir: the tracker output folder.
    """

    method: str
    sequence: str
    frames: np.ndarray
    add: np.ndarray
    adds: np.ndarray
    t_err: np.ndarray
    r_err: np.ndarray
    diameter: float
    visib: np.ndarray | None = None
    states: list[str] | None = None
    scale: ScaleRecord | None = None
    pred_dir: Path | None = None

    @property
    def has_pose(self) -> np.ndarray:
        """(N,) bool: a usable predicted pose."""
        return np.isfinite(self.t_err)

    @property
    def ok(self) -> np.ndarray:
        """(N,) bool: ADD-S < 0.1 x diameter."""
        return self.adds < RECALL_FRACTION * self.diameter


def _pred_stems(gt: GtSequence, out: TrackOutput) -> list[str]:
    """(N,) the predicted pose file stem of each frame: the frame's own stem; outputs of older rgbtrack
    versions name frames by index (``{i:06d}``) when the rgb frames are named otherwise. EvalError for a
    pose file that is no frame of the sequence."""
    files = out.pose_stems()
    index_names = [f"{i:06d}" for i in range(len(gt.stems))]
    by_index = list(gt.stems) != index_names and not files & set(gt.stems) and bool(files)
    names = index_names if by_index else list(gt.stems)
    extra = sorted(files - set(names))
    if extra:
        raise EvalError(f"{out.path('pose', stem=extra[0])}: no such frame in {gt.seq_dir} "
                        f"({len(gt.stems)} frames); is it the tracker output of another sequence?")
    return names


def _bop_visibility(gt: GtSequence, n: int) -> np.ndarray | None:
    """(n,) visible fraction of the tracked object (instance 0) per frame from the BOP copy, or None."""
    if gt.bop is None:
        return None
    ds = BopDataset(gt.bop[0], BOP_TEST_SPLIT)
    im_ids = ds.im_ids(gt.bop[1])
    if len(im_ids) != n:
        raise EvalError(f"{gt.bop[0] / BOP_TEST_SPLIT / gt.name}: {len(im_ids)} frames, but {gt.seq_dir} has {n}")
    return np.array([ds.gt_info(gt.bop[1], i)[0].visib_fract for i in im_ids], np.float64)


def sequence_errors(gt: GtSequence, pred_dir: str | os.PathLike | None, obj: ObjectModel, method: str = "",
                    pts: np.ndarray | None = None) -> SequenceErrors:
    """Per-frame ADD, ADD-S, translation and rotation errors of one tracker output against one sequence.

    Args:
        gt: the ground-truth sequence; frames without an annotated pose are left out.
        pred_dir: the tracker output folder (``TrackOutput``: ob_in_cam/, optional track_log.csv and
            scale.json); None: the method has no output for this sequence, every frame fails.
        obj: the object (its diameter; model points from it unless ``pts`` is given).
        method: name to carry along.
        pts: (P, 3) model points in the user's mesh frame, metres (default ``obj.model_points_user()``).
    """
    out = None if pred_dir is None else TrackOutput(pred_dir)
    pts = obj.model_points_user() if pts is None else np.asarray(pts, np.float64)
    stems = _pred_stems(gt, out) if out is not None else []
    n = len(gt.stems)
    frames, rows = [], []
    for i in range(n):
        gp = gt.gt_path(i)
        if not gp.is_file():
            continue
        G = read_pose(gp)
        T = out.read_pose(stems[i]) if out is not None else None
        frames.append(i)
        if T is None:
            rows.append((np.inf,) * 4)
            continue
        R, t, Rg, tg = T[:3, :3], T[:3, 3], G[:3, :3], G[:3, 3]
        rows.append((pose_error.add(R, t, Rg, tg, pts), pose_error.adds(R, t, Rg, tg, pts),
                     pose_error.te(t, tg), pose_error.re(R, Rg)))
    if not frames:
        raise EvalError(f"{gt.seq_dir}: no frame has an annotated pose")
    frames = np.array(frames, int)
    err = np.array(rows, np.float64).reshape(-1, 4)
    visib = _bop_visibility(gt, n)
    states = None if out is None else out.read_states()
    return SequenceErrors(
        method=method, sequence=gt.name, frames=frames, add=err[:, 0], adds=err[:, 1], t_err=err[:, 2],
        r_err=err[:, 3], diameter=float(obj.diameter), visib=None if visib is None else visib[frames],
        states=None if states is None else [states.get(stems[i], "") for i in frames],
        scale=None if out is None else out.read_scale(), pred_dir=None if out is None else out.root,
    )


def occlusion_runs(visib: np.ndarray, min_run: int = FULL_OCCLUSION_MIN_FRAMES) -> list[tuple[int, int]]:
    """Full occlusions: runs of >= min_run frames with visible fraction <= 0.

    visib: (N,). Returns [(start, end)] with end exclusive (the first visible frame after it, N when the
    sequence ends invisible).
    """
    return true_runs(np.asarray(visib, np.float64) <= 0, min_run)


def frames_to_recover(ok: np.ndarray, back: int, stop: int | None = None) -> int | None:
    """Frames from the object's return (frame ``back``) until the first good frame, before ``stop``.

    ok: (N,) bool per frame (ADD-S < 0.1 d). 0 = good on the frame it is visible again; None = never.
    """
    hits = np.nonzero(np.asarray(ok, bool)[back:stop])[0]
    return int(hits[0]) if len(hits) else None


def recovery(e: SequenceErrors) -> dict | None:
    """Full occlusions of a sequence and the frames to recover after each; None without visibility.

    Returns:
        {"occluded_frames": frames inside full occlusions, "occlusions": [[start, end), ...],
         "recover_frames": [int | None per occlusion that ends before the sequence does]}.
    """
    if e.visib is None:
        return None
    runs = occlusion_runs(e.visib)
    ok = e.ok
    recover = []
    for k, (_, end) in enumerate(runs):
        if end < len(ok):
            stop = runs[k + 1][0] if k + 1 < len(runs) else None
            recover.append(frames_to_recover(ok, end, stop))
    return {"occluded_frames": int(sum(b - a for a, b in runs)),
            "occlusions": [[int(e.frames[a]), int(e.frames[b - 1]) + 1] for a, b in runs],
            "recover_frames": recover}


def _mean(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else None


def summarize(errs: Sequence[SequenceErrors]) -> dict:
    """Metrics over the frames of one or several sequences, pooled.

    Returns:
        add_auc, adds_auc (trapezoid, FoundationPose), add_auc_vocap, adds_auc_vocap (YCB-Video), recall
        (ADD-S < 0.1 x diameter over all frames), t_err_m and r_err_deg (means over frames with a pose, None
        when there is none), frames, missing (frames without a usable pose).
    """
    add = np.concatenate([e.add for e in errs])
    adds = np.concatenate([e.adds for e in errs])
    rel = np.concatenate([e.adds / e.diameter for e in errs])
    t_err = np.concatenate([e.t_err for e in errs])
    r_err = np.concatenate([e.r_err for e in errs])
    return {
        "add_auc": metrics.auc(add, max_threshold=AUC_MAX_M),
        "adds_auc": metrics.auc(adds, max_threshold=AUC_MAX_M),
        "add_auc_vocap": metrics.auc_vocap(add, max_threshold=AUC_MAX_M),
        "adds_auc_vocap": metrics.auc_vocap(adds, max_threshold=AUC_MAX_M),
        "recall": metrics.recall(rel, RECALL_FRACTION),
        "t_err_m": _mean(t_err),
        "r_err_deg": _mean(r_err),
        "frames": int(len(adds)),
        "missing": int((~np.isfinite(t_err)).sum()),
    }


def sequence_summary(e: SequenceErrors) -> dict:
    """``summarize`` of one sequence plus its diameter, full occlusions / recovery and scale result."""
    out = {**summarize([e]), "diameter_m": e.diameter}
    rec = recovery(e)
    if rec is not None:
        out.update(rec)
    if e.scale is not None:
        out["scale"] = {**e.scale.to_json(), "true_scale": e.scale.true_scale, "rel_error": e.scale.rel_error}
    return out


@dataclass
class Evaluation:
    """All methods against one ground truth.

    Attributes:
        gt: {sequence: GtSequence}.
        errors: {method: {sequence: SequenceErrors}}.
        has_visibility: the ground truth has the BOP copy (visibility per frame).
    """

    gt: dict[str, GtSequence]
    errors: dict[str, dict[str, SequenceErrors]]

    @property
    def has_visibility(self) -> bool:
        return any(e.visib is not None for seqs in self.errors.values() for e in seqs.values())

    @property
    def has_scale(self) -> bool:
        return any(e.scale is not None for seqs in self.errors.values() for e in seqs.values())

    def metrics(self) -> dict:
        """{method: {"sequences": {seq: sequence_summary}, "overall": summarize(all its frames)}}."""
        return {m: {"sequences": {s: sequence_summary(e) for s, e in seqs.items()},
                    "overall": {**summarize(list(seqs.values())), "sequences": len(seqs)}}
                for m, seqs in self.errors.items()}


def evaluate(pred: str | os.PathLike, gt: str | os.PathLike, mesh: str | os.PathLike | None = None,
             units: str = "auto", exclude: Iterable[str | os.PathLike] = ()) -> Evaluation:
    """Errors of every method and sequence found under ``pred`` against ``gt`` (see the module docstring).

    Args:
        mesh: one mesh file for every sequence instead of each gt sequence's mesh/*.obj.
        units: the mesh file's units (m, cm, mm, auto); poses are metres.
        exclude: folders under pred to skip (the evaluation's own output).
    Raises:
        EvalError (folders), MeshError (mesh), ValueError (a malformed ground-truth file), naming the path.
    """
    gts = find_gt(gt)
    methods = find_methods(pred, gts, exclude)
    objects: dict[Path, ObjectModel] = {}

    def object_of(seq: GtSequence) -> ObjectModel:
        path = Path(mesh) if mesh else seq.mesh_path()
        if path not in objects:
            objects[path] = load_object(path, units=units)
        return objects[path]

    errors = {}
    for m, seqs in methods.items():
        errors[m] = {}
        for s in gts:
            pred_dir = seqs.get(s)
            if pred_dir is None:
                log.warning("%s: method %r has no output for sequence %s; all its frames count as failed", pred, m, s)
            errors[m][s] = sequence_errors(gts[s], pred_dir, object_of(gts[s]), method=m)
    return Evaluation(gt=gts, errors=errors)
