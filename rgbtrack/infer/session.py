"""The public face of the package: a tracker called from the user's own loop (a camera callback, a ROS node).

    import cv2, rgbtrack
    tracker = rgbtrack.Tracker.from_bundle("bundle.pt", "mug.obj", K, units="mm", order="bgr")
    cap = cv2.VideoCapture(0)
    ok, frame = cap.read()
    tracker.start(frame)            # the first frame's mask from the bundle's detector (or mask=...)
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        res = tracker.step(frame)   # res.T_cam_obj (4, 4) metres, res.state, res.confidence

``python -m rgbtrack.track`` is a loop over this same class (``rgbtrack.infer.pipeline.run_objects``), so the
two give the same poses. Frames may be grey (H, W), RGB(A)/BGR(A) and 8- or 16-bit (``as_rgb8``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from rgbtrack.data.io import as_rgb8
from rgbtrack.errors import RgbtrackError
from rgbtrack.infer.build import build_estimator, build_multi, detect_mask
from rgbtrack.infer.estimator import PoseEstimator
from rgbtrack.infer.tracker import FrameResult, MultiTracker


@dataclass
class TrackResult:
    """One object's pose in one frame.

    T_cam_obj: (4, 4) the user's mesh frame in the camera's (OpenCV axes), metres; state: "tracking", "lost"
    or "recovering"; tracked: the pose was measured in this frame (False: the filter's prediction, e.g.
    while the object is hidden); confidence: 0..1, the 2D tracker's confidence in the object's mask on a
    tracked frame (1 where it reports none), 0 on a predicted one; details: everything the tracker logged
    (``FrameResult``: the loss tests, contour energy, stage times ...)."""

    T_cam_obj: np.ndarray
    state: str
    tracked: bool
    confidence: float
    details: FrameResult

    @classmethod
    def of(cls, r: FrameResult) -> TrackResult:
        conf = 0.0 if r.predicted else (1.0 if r.confidence is None else float(r.confidence))
        return cls(r.T_cam_obj, r.state.value, not r.predicted, conf, r)


class Tracker:
    """Register on a first frame, then track one object or several, frame by frame.

    Args:
        cfg: a composed track config (``rgbtrack.cli.compose("track", [...])``; its mode included).
        estimator: the bundle's networks and the objects' meshes (``rgbtrack.infer.pipeline.build_estimator``).
        K: (3, 3) intrinsics of the frames.
        order: "rgb" or "bgr" (OpenCV's ``VideoCapture`` / ``imread``): the frames' channel order.
        single: results are one ``TrackResult`` (one mesh given), else a list in the meshes' order.
    """

    def __init__(self, cfg: DictConfig, estimator: PoseEstimator, K: np.ndarray, order: str = "rgb",
                 single: bool = True):
        if order not in ("rgb", "bgr"):
            raise RgbtrackError(f"order: must be 'rgb' or 'bgr', got {order!r}")
        if single and len(estimator.objects) != 1:
            raise RgbtrackError(f"single=True needs one object, the estimator has {len(estimator.objects)}")
        self.cfg, self.est, self.order, self.single = cfg, estimator, order, single
        self.K = np.asarray(K, np.float64)
        if self.K.shape != (3, 3) or not np.isfinite(self.K).all():
            raise RgbtrackError(f"K: expected finite (3, 3) intrinsics, got shape {self.K.shape}")
        self.multi: MultiTracker | None = None
        self.frame = 0

    @classmethod
    def from_bundle(cls, bundle: str | Path, mesh: str | Path | Sequence[str | Path], K: np.ndarray,
                    units: str = "auto", mode: str = "rgbtrack", order: str = "rgb", device: str = "cpu",
                    overrides: Sequence[str] = ()) -> Tracker:
        """A tracker of ``mesh`` (a file, or a list of files: several objects) with ``bundle``'s networks.

        units: the mesh files' units (m, cm, mm, auto); mode: rgbtrack | paper | no_recovery; overrides:
        track config keys as on the command line (e.g. ``["contour.use=false"]``)."""
        from rgbtrack.config import compose
        from rgbtrack.infer.sources import TrackObject

        single = isinstance(mesh, (str, Path))
        meshes = [Path(mesh)] if single else [Path(m) for m in mesh]
        for m in meshes:
            if not m.is_file():
                raise RgbtrackError(f"{m}: no such mesh file")
        cfg = compose("track", [f"mode={mode}", f"device={device}", *overrides])
        cfg.bundle = str(bundle)
        objects = [TrackObject(m.stem, None, m, units, 1) for m in meshes]
        return cls(cfg, build_estimator(cfg, objects), K, order, single)

    def _frame(self, frame: np.ndarray) -> np.ndarray:
        try:
            return as_rgb8(frame, f"frame {self.frame}", self.order)
        except ValueError as e:
            raise RgbtrackError(str(e)) from None

    def _out(self, results: list[FrameResult]):
        self.frame += 1
        out = [TrackResult.of(r) for r in results]
        return out[0] if self.single else out

    def detect(self, rgb: np.ndarray, obj: int, where: str | None = None) -> np.ndarray:
        """Object ``obj``'s mask (H, W) bool in an RGB frame from the bundle's detector (``detect_mask``)."""
        return detect_mask(self.cfg, self.est, rgb, obj, where or f"frame {self.frame}")

    def start(self, frame: np.ndarray, mask: np.ndarray | Sequence[np.ndarray | None] | None = None):
        """Register on ``frame`` from the objects' masks ((H, W) bool or 0/255, one per object; None: the
        bundle's detector finds it) -> ``TrackResult`` (or one per object). Starts a new track."""
        rgb = self._frame(frame)
        n = len(self.est.objects)
        masks = [mask] if self.single or mask is None else list(mask)
        masks = masks * n if mask is None else masks
        if len(masks) != n:
            raise RgbtrackError(f"start: {n} objects but {len(masks)} masks")
        masks = [self.detect(rgb, k) if m is None else self._mask(m, rgb.shape[:2]) for k, m in enumerate(masks)]
        self.prepare(rgb.shape[:2])
        for tr in self.multi.trackers:
            tr.reset()
        return self._out(self.multi.start(rgb, masks))

    def prepare(self, image_size: tuple[int, int]) -> None:
        """Build the per-object trackers for frames of ``image_size`` (H, W) now, so that a bad setting (a 2D
        tracker's missing checkpoint ...) fails before any output is written; ``start`` does it otherwise."""
        if self.multi is None or self.multi.trackers[0].hw != tuple(image_size):
            self.multi = build_multi(self.cfg, self.est, self.K, tuple(image_size))

    def _mask(self, m: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
        m = np.asarray(m)
        if m.ndim == 3:
            m = m[..., 0]
        if m.shape != hw:
            raise RgbtrackError(f"frame {self.frame}: the mask is {m.shape[::-1]} but the frame {hw[::-1]}")
        return m > 0

    def step(self, frame: np.ndarray):
        """Track the next frame -> ``TrackResult`` (or one per object)."""
        if self.multi is None:
            raise RgbtrackError("step() before start(): the first frame needs a mask (or the detector)")
        return self._out(self.multi.step(self._frame(frame)))

    def skip(self):
        """A frame that could not be read: the filter's prediction -> ``TrackResult`` (or one per object)."""
        if self.multi is None:
            raise RgbtrackError("skip() before start()")
        return self._out(self.multi.skip())
