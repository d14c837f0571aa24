"""Every on-disk layout rgbtrack reads or writes, declared once (like bop_toolkit's dataset_params).

Path templates are format strings relative to the folder named in the comment; the big formats have
their reader and writer in ``rgbtrack.data.bop`` (BOP datasets) and ``rgbtrack.data.demo_layout``
(FoundationPose demo / YCBInEOAT sequences), built on these templates. The small ones are read and
written here, each as a pair: pose / intrinsics text matrices, the tracker's output folder
(``TrackOutput``: ob_in_cam/, track_log.csv, summary.json, scale.json, overlays) and the BOP results CSV.
The folders of the other stages are declared here and written by their stage: a training run's folder
(``RUN_PATHS``, ``rgbtrack.train.loop``; its bundle.pt read by ``rgbtrack.models.bundle``), the training
caches in a data folder (``CACHE_PATHS``, ``rgbtrack.train.samples`` / ``.segmentation``), the user's cache of
template banks (``user_cache_dir``, ``USER_CACHE_PATHS``; ``rgbtrack.render.templates`` is told the file) and
an evaluation's output folder (``EVAL_PATHS``, ``rgbtrack.eval.report`` / ``.pipeline``).

Inside rgbtrack lengths are metres; millimetres exist only in BOP files (``MM_PER_M``) and in the
demo layout's depth PNGs.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import re
import shutil
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from rgbtrack.data.io import IMAGE_SUFFIXES, write_bytes_atomic, write_json_atomic
from rgbtrack.errors import RgbtrackError

log = logging.getLogger(__name__)

MM_PER_M = 1000.0
# ---- BOP (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md) -----------------
# Model paths are relative to the models folder, scene files to the scene folder.
BOP_PATHS = MappingProxyType(
    {
        "models_dir": "models",
        "models_info": "models_info.json",
        "model": "obj_{obj_id:06d}.ply",
        "scene_dir": "{split}/{scene_id:06d}",
        "rgb": "rgb/{im_id:06d}{ext}",
        "depth": "depth/{im_id:06d}.png",
        "mask": "mask/{im_id:06d}_{gt_id:06d}.png",
        "mask_visib": "mask_visib/{im_id:06d}_{gt_id:06d}.png",
        "scene_gt": "scene_gt.json",
        "scene_camera": "scene_camera.json",
        "scene_gt_info": "scene_gt_info.json",
    }
)
BOP_RGB_EXTS = (".jpg", ".png")
BOP_TRAIN_SPLIT = "train_pbr"
BOP_TEST_SPLIT = "test"

# ---- FoundationPose demo / YCBInEOAT sequence folder (relative to SEQ) -------------------------------------
DEMO_PATHS = MappingProxyType(
    {
        "rgb_dir": "rgb",
        "depth": "depth/{stem}.png",
        "mask": "masks/{stem}.png",
        "object_mask": "masks/{stem}_{name}.png",  # several objects: the first frame's mask of each
        "object_mesh": "mesh/{name}.obj",  # ... and its mesh
        "pose": "annotated_poses/{stem}.txt",
        "pose_dir": "annotated_poses",
        "cam_K": "cam_K.txt",
        "mesh_dir": "mesh",
    }
)

# ---- gen_data's output folder (relative to OUT) ------------------------------------------------------------
GEN_PATHS = MappingProxyType(
    {
        "manifest": "rgbtrack_gen.json",  # what the folder was made from (objects, units, seed, renderer)
        "sequences": "sequences",  # mode=sequence: sequences/{scene_id:06d}/ in the demo layout
        "sequence": "sequences/{scene_id:06d}",
    }
)
GEN_SPLIT = MappingProxyType({"train": BOP_TRAIN_SPLIT, "sequence": BOP_TEST_SPLIT})

# ---- the tracker's output folder (relative to OUT of python -m rgbtrack.track) -----------------------------
TRACK_PATHS = MappingProxyType(
    {
        "pose_dir": "ob_in_cam",
        "pose": "ob_in_cam/{stem}.txt",
        "log": "track_log.csv",
        "summary": "summary.json",
        "scale": "scale.json",
        "bop_results": "results_bop.csv",
        "overlay": "overlay/{stem}.png",
        "video": "overlay.mp4",
    }
)

# ---- a training run's folder (relative to RUNDIR, out= of python -m rgbtrack.train) -------------------------
RUN_PATHS = MappingProxyType(
    {
        "checkpoints": "checkpoints",
        "checkpoint": "checkpoints/step_{step:07d}.pt",  # the last keep_checkpoints of them stay
        "last": "checkpoints/last.pt",  # what a rerun resumes from
        "best": "checkpoints/best.pt",  # the best validation's; the bundle's weights when there is one
        "tb": "tb",  # tensorboard event files
        "bundle": "bundle.pt",  # written when the run ends; a run folder stands for it (models.bundle.bundle_path)
    }
)

# ---- the training caches of a gen_data folder (relative to DATA; the files relative to one cache) ---------
CACHE_PATHS = MappingProxyType(
    {
        "root": "rgbtrack_cache",
        "cache": "rgbtrack_cache/{key}",  # one per spec, named by its hash (seg_<hash>: the segmenter's)
        "meta": "meta.json",  # written last: a cache is complete when it has one
        "chunk": "chunk_{chunk:05d}.npz",  # each written atomically; an interrupted build resumes
    }
)

# ---- the user's cache (relative to user_cache_dir()) --------------------------------------------------------
USER_CACHE_ENV = "RGBTRACK_CACHE"  # its folder; default $XDG_CACHE_HOME/rgbtrack, else ~/.cache/rgbtrack
USER_CACHE_PATHS = MappingProxyType(
    {
        "templates": "templates",
        "template_bank": "templates/{key}.npz",  # render.templates.template_bank's file; key: bank_key(...)
    }
)

# ---- an evaluation's output folder (relative to OUT of python -m rgbtrack.eval) ----------------------------
EVAL_PATHS = MappingProxyType(
    {
        "metrics": "metrics.json",  # settings, definitions, per method per sequence and pooled (or bop19)
        "table_md": "table_{name}.md",  # name: tracking | recovery | scale (eval.report)
        "table_csv": "table_{name}.csv",
        "plots_dir": "plots",
        "plot": "plots/{method}_{seq}.png",
        "compare_plot": "plots/compare_{seq}.png",
        "heldout_table": "table_heldout.md",  # beside the evaluations of the held-out sets (scripts/ablation.py)
    }
)

# ---- BOP results CSV (bop_toolkit's format; R row-major, t in mm) ------------------------------------------
BOP_RESULTS_FIELDS = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


class LayoutError(RgbtrackError):
    """A file of one of these layouts is missing or malformed; the message names it."""


def read_gen_manifest(folder: str | os.PathLike) -> dict | None:
    """gen_data's manifest of a folder (generator, mode, seed, units, renderer, objects, scene: what made it
    and its seed pool), or None for a folder gen_data did not make (an external BOP dataset)."""
    path = Path(folder) / GEN_PATHS["manifest"]
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise LayoutError(f"{path}: unreadable gen_data manifest ({e})") from None


def as_glob(template: str) -> str:
    """A path template with each ``{field}`` as ``*``: the glob of every file it names."""
    return re.sub(r"\{[^{}]*\}", "*", template)


def train_cache_dir(data_dir: str | os.PathLike, key: str) -> Path:
    """The folder of the training cache ``key`` (its spec's ``key()``) in the gen_data folder ``data_dir``."""
    return Path(data_dir) / CACHE_PATHS["cache"].format(key=key)


def user_cache_dir() -> Path:
    """The user's cache: $RGBTRACK_CACHE, else $XDG_CACHE_HOME/rgbtrack, else ~/.cache/rgbtrack."""
    if os.environ.get(USER_CACHE_ENV):
        return Path(os.environ[USER_CACHE_ENV])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "rgbtrack"


def template_bank_file(key: str, root: str | os.PathLike | None = None) -> Path:
    """The cache file of the template bank ``key`` (``rgbtrack.render.templates.bank_key``) under ``root``
    (default: ``user_cache_dir()``)."""
    return Path(user_cache_dir() if root is None else root) / USER_CACHE_PATHS["template_bank"].format(key=key)


def frame_stem(i: int) -> str:
    """The file stem of frame ``i`` of sequences rgbtrack writes (``000042``)."""
    return f"{i:06d}"


def image_files(folder: Path) -> list[Path]:
    """The image files (IMAGE_SUFFIXES) directly in ``folder``, sorted by name ([] when it is missing)."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


# ---- text matrices (cam_K.txt, poses) ------------------------------------------------------------------------


def read_matrix(path: str | os.PathLike, shape: tuple[int, int]) -> np.ndarray:
    """A whitespace-separated number matrix of ``shape`` -> float64. FileNotFoundError / ValueError name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path.name}: no such file {path}")
    try:
        M = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as e:
        raise LayoutError(f"{path}: not a whitespace-separated number matrix ({str(e).splitlines()[0]})") from None
    if M.shape != shape:
        raise LayoutError(f"{path}: expected a {shape[0]}x{shape[1]} matrix, got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise LayoutError(f"{path}: non-finite values")
    return M


def write_matrix(path: str | os.PathLike, M: np.ndarray, shape: tuple[int, int]) -> Path:
    """Writes a finite ``shape`` matrix as text rows, atomically; repr floats, so a round trip is exact."""
    M = np.asarray(M, np.float64)
    if M.shape != shape or not np.all(np.isfinite(M)):
        raise ValueError(f"{Path(path).name}: must be a finite {shape} matrix, got shape {M.shape}")
    return write_bytes_atomic(path, "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in M).encode())


def read_cam_K(path: str | os.PathLike) -> np.ndarray:
    """cam_K.txt -> (3, 3) float64."""
    return read_matrix(path, (3, 3))


def write_cam_K(path: str | os.PathLike, K: np.ndarray) -> Path:
    """(3, 3) intrinsics as cam_K.txt."""
    return write_matrix(path, K, (3, 3))


def read_pose(path: str | os.PathLike) -> np.ndarray:
    """A 4x4 pose text file -> (4, 4) float64, metres."""
    return read_matrix(path, (4, 4))


def write_pose(path: str | os.PathLike, T: np.ndarray) -> Path:
    """A (4, 4) transform in metres as 4 text rows."""
    return write_matrix(path, T, (4, 4))


# ---- BOP results CSV -------------------------------------------------------------------------------------------


@dataclass
class BopResult:
    """One row of a BOP results CSV: R (3, 3), t (3,) metres (mm in the file), time in seconds (-1: unknown)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0

    def row(self) -> str:
        R = " ".join(f"{x:.6f}" for x in np.asarray(self.R, np.float64).ravel())
        t = " ".join(f"{x:.3f}" for x in np.asarray(self.t, np.float64) * MM_PER_M)
        return f"{self.scene_id},{self.im_id},{self.obj_id},{self.score:.4f},{R},{t},{self.time:.4f}"


def write_bop_results(path: str | os.PathLike, results: Iterable[BopResult]) -> Path:
    """Writes a BOP results CSV (header included) atomically."""
    text = ",".join(BOP_RESULTS_FIELDS) + "\n" + "".join(r.row() + "\n" for r in results)
    return write_bytes_atomic(path, text.encode())


def read_bop_results(path: str | os.PathLike) -> list[BopResult]:
    """Every row of a BOP results CSV; LayoutError naming the file and row for a malformed one."""
    path = Path(path)
    if not path.is_file():
        raise LayoutError(f"{path}: results file not found")
    out = []
    with path.open(newline="") as f:
        for n, row in enumerate(csv.DictReader(f), start=2):
            try:
                out.append(BopResult(int(row["scene_id"]), int(row["im_id"]), int(row["obj_id"]), float(row["score"]),
                                     np.array(row["R"].split(), float).reshape(3, 3),
                                     np.array(row["t"].split(), float).reshape(3) / MM_PER_M,
                                     float(row.get("time") or -1.0)))
            except (KeyError, ValueError, TypeError, AttributeError) as e:
                raise LayoutError(f"{path}: row {n} is not a BOP result ({type(e).__name__}: {e})") from None
    if not out:
        raise LayoutError(f"{path}: no results")
    return out


# ---- the tracker's output folder ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScaleRecord:
    """scale.json: how the mesh's scale was recovered (``mode``), the factor found, and the true factor
    when the sequence's ground truth knows it (gen_data / the ablation script add it), else None."""

    mode: str
    recovered_scale: float
    true_scale: float | None = None

    @property
    def rel_error(self) -> float | None:
        """|recovered - true| / true, None without a true scale."""
        if self.true_scale is None:
            return None
        return abs(self.recovered_scale - self.true_scale) / abs(self.true_scale)

    def to_json(self) -> dict:
        out = {"mode": self.mode, "recovered_scale": self.recovered_scale}
        if self.true_scale is not None:
            out["true_scale"] = self.true_scale
        return out

    @classmethod
    def from_json(cls, d: Mapping, path: Path) -> ScaleRecord:
        try:
            rec = cls(str(d.get("mode", "unknown")), float(d["recovered_scale"]),
                      None if d.get("true_scale") is None else float(d["true_scale"]))
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise LayoutError(f"{path}: expected JSON with a number recovered_scale ({e!r})") from None
        vals = [v for v in (rec.recovered_scale, rec.true_scale) if v is not None]
        if not all(np.isfinite(v) and v > 0 for v in vals):
            raise LayoutError(f"{path}: scale factors must be positive, got {vals}")
        return rec


# One row per frame; "times" holds the seconds per stage as "stage=s;stage=s" (stages differ by state);
# energy: the contour energy of the judged pose; refiner: 1 where the network step ran; area_depth /
# rotation_switch: 1 where the mask's area was fused as depth / the rotation check replaced the pose.
TRACK_LOG_FIELDS = ("frame", "im_id", "state", "predicted", "score", "mask_area", "center_px", "area_gap",
                    "energy", "refiner", "reasons", "area_depth", "rotation_switch", "seconds", "times")


class TrackOutput:
    """The tracker's output folder OUT: ``TRACK_PATHS``, frames named by the input frames' stems.

    ``create`` refuses a folder that already holds files unless ``overwrite`` (then it is emptied), so
    an earlier run's poses never sit beside the new ones. The log is appended and flushed frame by frame,
    so an interrupted run leaves a readable log of the frames it did.
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self._log = None
        self._log_writer = None

    @classmethod
    def create(cls, root: str | os.PathLike, overwrite: bool = False, poses: bool = True) -> TrackOutput:
        """An empty output folder (LayoutError when it holds files, unless ``overwrite``); ``poses``: make
        ob_in_cam/ (not for the root of several objects' folders)."""
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise LayoutError(f"{root}: out exists and is not a folder")
        if root.is_dir() and any(root.iterdir()):
            if not overwrite:
                raise LayoutError(f"{root}: out is not empty (an earlier run?); choose another out or pass "
                                  f"overwrite=true to replace it")
            for p in root.iterdir():
                shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        (root / TRACK_PATHS["pose_dir"] if poses else root).mkdir(parents=True, exist_ok=True)
        return cls(root)

    def path(self, key: str, **fmt) -> Path:
        return self.root / TRACK_PATHS[key].format(**fmt)

    # writers
    def write_pose(self, stem: str, T_cam_obj: np.ndarray) -> Path:
        return write_pose(self.path("pose", stem=stem), T_cam_obj)

    def log_frame(self, row: Mapping) -> None:
        """Appends one frame's row (TRACK_LOG_FIELDS) to track_log.csv and flushes."""
        if self._log is None:
            self._log = open(self.path("log"), "w", newline="")  # noqa: SIM115 - kept open for the run
            self._log_writer = csv.DictWriter(self._log, TRACK_LOG_FIELDS)
            self._log_writer.writeheader()
        self._log_writer.writerow(row)
        self._log.flush()

    def close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    def write_summary(self, summary: Mapping) -> Path:
        return write_json_atomic(self.path("summary"), dict(summary))

    def write_scale(self, scale: ScaleRecord) -> Path:
        return write_json_atomic(self.path("scale"), scale.to_json())

    def write_bop_results(self, results: Iterable[BopResult]) -> Path:
        return write_bop_results(self.path("bop_results"), results)

    # readers
    def pose_stems(self) -> set[str]:
        d = self.root / TRACK_PATHS["pose_dir"]
        return {p.stem for p in d.glob("*.txt")} if d.is_dir() else set()

    def read_pose(self, stem: str) -> np.ndarray | None:
        """(4, 4) pose of frame ``stem``, or None when it is missing, malformed or not finite (a failed frame)."""
        try:
            return read_pose(self.path("pose", stem=stem))
        except (FileNotFoundError, ValueError):
            return None

    def read_states(self) -> dict[str, str] | None:
        """{frame stem: tracker state} from track_log.csv (rows of a cut-off last line skipped); None without a log."""
        path = self.path("log")
        if not path.is_file():
            return None
        states = {}
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                stem, state = row.get("im_id") or "", row.get("state")
                if not stem and (row.get("frame") or "").isdigit():  # logs that name frames by index only
                    stem = frame_stem(int(row["frame"]))
                if stem and state:
                    states[stem] = state
        return states

    def read_scale(self) -> ScaleRecord | None:
        path = self.path("scale")
        if not path.is_file():
            return None
        try:
            d = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise LayoutError(f"{path}: not JSON ({e})") from None
        return ScaleRecord.from_json(d, path)

    def read_summary(self) -> dict | None:
        path = self.path("summary")
        return json.loads(path.read_text()) if path.is_file() else None

