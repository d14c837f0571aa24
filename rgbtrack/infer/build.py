"""Building a tracker from a composed track config: the bundle's estimator, the registrar, one
``ObjectTracker`` per object and the ``MultiTracker`` over them. ``rgbtrack.Tracker`` (``session``) and the CLI
(``pipeline``) both build through here."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from omegaconf import DictConfig

from rgbtrack.config import plain, value
from rgbtrack.data.objects import load_object
from rgbtrack.errors import RgbtrackError
from rgbtrack.infer.contour import ContourRefiner, ContourSettings
from rgbtrack.infer.depth_cue import AreaDepthCue
from rgbtrack.infer.estimator import PoseEstimator
from rgbtrack.infer.features import FeatureRefiner, FeatureSettings
from rgbtrack.infer.kalman import PoseKalman
from rgbtrack.infer.mask_tracker import make_mask_tracker
from rgbtrack.infer.recovery import Recovery
from rgbtrack.infer.register import RegisterSettings, Registrar
from rgbtrack.infer.sources import TrackObject
from rgbtrack.infer.state import LossThresholds
from rgbtrack.infer.tracker import MultiTracker, ObjectTracker, TrackSettings
from rgbtrack.render import renderer_from_config


def build_estimator(cfg: DictConfig, objects: Sequence[TrackObject], scale: float = 1.0,
                    renderer=None) -> PoseEstimator:
    """The bundle's networks and a renderer for the objects' meshes (scaled by ``scale``), object i of the
    estimator being ``objects[i]``; ``renderer``: one to reuse (its meshes are replaced), else the one
    cfg.renderer chooses."""
    objs = [load_object(o.mesh_path, units=o.units, scale=scale) for o in objects]
    return PoseEstimator.from_bundle(cfg.bundle, objs, renderer=renderer or renderer_from_config(cfg.renderer),
                                     device=str(cfg.device), untrained=value(cfg, "untrained", bool),
                                     precision=str(cfg.precision), batch_size=value(cfg, "batch_size", int))


def registrar(cfg: DictConfig, estimator: PoseEstimator) -> Registrar:
    """The register node's search."""
    return Registrar(estimator, RegisterSettings.from_config(cfg.register))


def build_tracker(cfg: DictConfig, estimator: PoseEstimator, K: np.ndarray, image_size: tuple[int, int],
                  obj: int = 0) -> ObjectTracker:
    """A tracker for object ``obj`` of ``estimator`` set up by a composed track config (its mode included),
    for frames of ``image_size`` (H, W) under intrinsics K (3, 3)."""
    settings = TrackSettings.from_config(cfg.track)
    o = estimator.objects[obj]
    mask_tracker = None
    if settings.recovery:
        mask_tracker = make_mask_tracker(device=str(cfg.device), segmenter=estimator.segmenter, object_name=o.name,
                                         diameter=o.diameter, bundle=str(cfg.bundle), **plain(cfg.mask_tracker))
    contour, contour_model = None, None
    c = ContourSettings.from_config(cfg.contour)
    if c.use:
        contour, contour_model = ContourRefiner(c), estimator.contour_model(obj, c.views, c.points)
    f = FeatureSettings.from_config(cfg.features)
    reg = registrar(cfg, estimator)
    return ObjectTracker(
        estimator, obj, K, image_size, registrar=reg,
        recovery=Recovery(reg, settings.recovery_hypotheses, settings.recovery_iterations,
                          settings.rotation_check_margin, settings.recovery_keep),
        mask_tracker=mask_tracker, kalman=PoseKalman.from_config(cfg.kalman),
        thresholds=LossThresholds.from_config(cfg.thresholds), settings=settings, contour=contour,
        contour_model=contour_model, features=FeatureRefiner(estimator.renderer, f) if f.use else None,
        depth_cue=AreaDepthCue(image_size, settings.area_jump))


def build_multi(cfg: DictConfig, estimator: PoseEstimator, K: np.ndarray, image_size: tuple[int, int]) -> MultiTracker:
    """One tracker per object of ``estimator`` (``build_tracker``), run together."""
    return MultiTracker([build_tracker(cfg, estimator, K, image_size, k) for k in range(len(estimator.objects))])


def detect_mask(cfg: DictConfig, estimator: PoseEstimator, rgb: np.ndarray, obj: int, where: str) -> np.ndarray:
    """Object ``obj``'s mask (H, W) bool in an RGB frame, from the bundle's detector (the segmenter with no
    prior): ``mask=auto``. One-line errors, naming ``where``, for a bundle without a segmenter and when
    nothing confident is found."""
    o = estimator.objects[obj]
    if estimator.segmenter is None:
        raise RgbtrackError(f"mask=auto: {cfg.bundle} holds no segmenter to find the object (train one with "
                            "python -m rgbtrack.train model=segmenter, export it with segmenter=RUNDIR, or give the "
                            "first frame's mask)")
    det = make_mask_tracker("learned", segmenter=estimator.segmenter, object_name=o.name, diameter=o.diameter,
                            bundle=str(cfg.bundle), learned=plain(cfg.mask_tracker.learned))
    mask, conf = det.detect(rgb)
    th = value(cfg.thresholds, "min_confidence", float)
    if not mask.any() or conf < th:
        raise RgbtrackError(f"{where}: mask=auto found no confident {o.name} (confidence {conf:.2f} < {th}); give "
                            "the first frame's mask with mask=FILE")
    return mask
