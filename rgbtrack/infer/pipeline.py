"""A tracking run: a sequence in, the tracker's output folder out (``rgbtrack.data.layouts.TrackOutput``).

``python -m rgbtrack.track`` is a thin entry over ``run``; scripts build estimators and trackers with
``build_estimator`` / ``build_tracker`` and call ``run_sequence`` themselves.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

import cv2
from omegaconf import DictConfig
from tqdm import tqdm

from rgbtrack.config import build, plain, value
from rgbtrack.data.io import write_image_atomic
from rgbtrack.data.layouts import BopResult, ScaleRecord, TrackOutput
from rgbtrack.data.objects import load_object
from rgbtrack.errors import ConfigError, RgbtrackError
from rgbtrack.infer.contour import ContourRefiner, ContourSettings
from rgbtrack.infer.estimator import Observation, PoseEstimator
from rgbtrack.infer.features import FeatureRefiner, FeatureSettings
from rgbtrack.infer.kalman import PoseKalman
from rgbtrack.infer.mask_tracker import make_mask_tracker
from rgbtrack.infer.overlay import draw_pose
from rgbtrack.infer.register import RegisterSettings, Registrar
from rgbtrack.infer.scale import scale_binary_search, scale_from_depth, scale_from_distance, scale_from_size
from rgbtrack.infer.sources import TrackInput, open_input
from rgbtrack.infer.state import LossThresholds, TrackState
from rgbtrack.infer.tracker import FrameResult, Tracker, TrackSettings, track_all

log = logging.getLogger("rgbtrack.track")

# What each mode changes: the refiner's observed input, recovery on/off, whether depth is read, and settings
# of the track, kalman and register nodes it fixes. "paper" is RGBTrack as written (paper sections 4-5):
# Algorithm 1's binary search, refinement from the last pose, recovery from the filter's rotation and depth
# with no depth rounds, no mask-area depth, a plain constant-velocity filter with isotropic noise.
MODES = {
    "rgbtrack": {"input": "zero", "recovery": True, "depth": False},
    "paper": {"input": "zero", "recovery": True, "depth": False,
              "track": {"start": "last", "area_depth": False, "recovery_depth_rounds": 0,
                        "recovery_depth": "prediction", "coast_z_damping": 1.0, "output": "refined",
                        "rotation_check_every": 0},
              "kalman": {"r_depth_rel": None},
              "register": {"method": "binary_search"}},
    "last_depth": {"input": "last_depth", "recovery": True, "depth": False},
    "no_recovery": {"input": "zero", "recovery": False, "depth": False},
    "depth": {"input": "zero", "recovery": True, "depth": True},
}
SCALE_MODES = ("none", "depth", "distance", "size")


def build_estimator(cfg: DictConfig, inp: TrackInput, scale: float = 1.0, renderer=None) -> PoseEstimator:
    """The bundle's networks and a renderer for the sequence's meshes (scaled by ``scale``), object i of the
    estimator being ``inp.objects[i]``; ``renderer``: one to reuse (its meshes are replaced), else a new one
    of cfg.renderer's backend."""
    objs = [load_object(o.mesh_path, units=o.units, scale=scale) for o in inp.objects]
    return PoseEstimator.from_bundle(cfg.bundle, objs, renderer=renderer or cfg.renderer.backend,
                                     device=str(cfg.device), untrained=value(cfg, "untrained", bool),
                                     precision=str(cfg.precision), batch_size=value(cfg, "batch_size", int))


def _mode(mode: str) -> dict:
    """What a track mode (``MODES``) changes; ConfigError for an unknown one."""
    if mode not in MODES:
        raise ConfigError(f"mode: must be one of {list(MODES)}, got {mode!r}")
    return MODES[mode]


def registrar(cfg: DictConfig, estimator: PoseEstimator, mode: str = "rgbtrack") -> Registrar:
    """The register node's search, with what the mode fixes."""
    return Registrar(estimator, build(RegisterSettings, cfg.register, where="register",
                                      **_mode(mode).get("register", {})))


def build_tracker(cfg: DictConfig, inp: TrackInput, estimator: PoseEstimator, mode: str, obj: int = 0) -> Tracker:
    """A tracker for object ``obj`` of ``estimator`` (``inp.objects[obj]``) set up by the track config and a
    mode (``MODES``)."""
    m = _mode(mode)
    settings = build(TrackSettings, cfg.track, where="track", input=m["input"], recovery=m["recovery"],
                     **m.get("track", {}))
    mask_tracker = None
    if settings.recovery:
        o = estimator.objects[obj]
        mask_tracker = make_mask_tracker(device=str(cfg.device), segmenter=estimator.segmenter, object_name=o.name,
                                         diameter=o.diameter, bundle=str(cfg.bundle), **plain(cfg.mask_tracker))
    contour, contour_model = None, None
    c = ContourSettings.from_config(cfg.contour)
    if c.use:
        contour, contour_model = ContourRefiner(c), estimator.contour_model(obj, c.views, c.points)
    f = FeatureSettings.from_config(cfg.features)
    return Tracker(estimator, obj, inp.K, inp.objects[obj].first_mask.shape, registrar=registrar(cfg, estimator, mode),
                   mask_tracker=mask_tracker, kalman=PoseKalman(**{**plain(cfg.kalman), **m.get("kalman", {})}),
                   thresholds=build(LossThresholds, cfg.thresholds, where="thresholds"), settings=settings,
                   contour=contour, contour_model=contour_model,
                   features=FeatureRefiner(estimator.renderer, f) if f.use else None)


def _log_row(i: int, stem: str, res: FrameResult, dt: float) -> dict:
    chk = res.check
    return {"frame": i, "im_id": stem, "state": res.state.value, "predicted": int(res.predicted),
            "score": "" if res.score is None else f"{res.score:.4f}", "mask_area": res.mask_area,
            "center_px": "" if chk is None or chk.center_px is None else f"{chk.center_px:.1f}",
            "area_gap": "" if chk is None or chk.area_gap is None else f"{chk.area_gap:.3f}",
            "reasons": "" if chk is None else "|".join(chk.reasons), "area_depth": int(res.area_depth),
            "rotation_switch": int(res.rotation_switch), "seconds": f"{dt:.4f}",
            "times": ";".join(f"{k}={v:.4f}" for k, v in res.times.items())}


def run_sequence(tracker: Tracker, inp: TrackInput, out: TrackOutput, use_depth: bool, overlay: bool = False,
                 video: bool = False, progress: bool = True,
                 on_frame: Callable[[int, FrameResult, Tracker], None] | None = None) -> dict:
    """Track one object (``inp.objects[tracker.obj]``) through every frame of ``inp`` into ``out``; -> the
    summary (also summary.json). See ``run_objects``."""
    return run_objects([tracker], inp, [out], use_depth, overlay, video, progress, on_frame)[0]


def run_objects(trackers: list[Tracker], inp: TrackInput, outs: list[TrackOutput], use_depth: bool,
                overlay: bool = False, video: bool = False, progress: bool = True,
                on_frame: Callable[[int, FrameResult, Tracker], None] | None = None,
                overlay_out: TrackOutput | None = None) -> list[dict]:
    """Track every frame of ``inp``, each tracker's object (``inp.objects[tracker.obj]``, sharing one
    estimator) into its own output folder; -> their summaries (also each folder's summary.json).

    The objects' refinements of a frame run as one network batch (``track_all``). Each frame's poses and log
    rows are written as they are tracked, so an interrupted run leaves what it did. A frame that cannot be
    read is a frame with no observation (``Tracker.skip``: the filter's prediction, flagged in the log) and a
    warning naming the file. Overlays draw every object into ``overlay_out`` (default: the first folder).
    on_frame(i, FrameResult, tracker): called after each frame and object (e.g. to collect results).
    """
    if use_depth and inp.depth(0) is None:
        raise RgbtrackError(f"{inp.name}: mode=depth needs depth images (depth/ folder)")
    overlay_out = overlay_out or outs[0]
    bounds = [tr.model.mesh.bounds + tr.model.offset for tr in trackers]  # the boxes in the user's mesh frames
    results, frames_out = [[] for _ in trackers], [[] for _ in trackers]
    writer = None
    t_all = time.perf_counter()
    try:
        for i in tqdm(range(len(inp)), desc=f"track {inp.name}", unit="frame", disable=not progress):
            stem = inp.stems[i]
            try:
                rgb = inp.rgb(i)
                depth = inp.depth(i) if use_depth else None
            except (ValueError, FileNotFoundError) as e:
                if i == 0:
                    raise
                log.warning("%s; frame %s has no observation, reporting the filter's prediction", e, stem)
                rgb = depth = None
            t0 = time.perf_counter()
            if i == 0:
                res = [tr.register(rgb, inp.objects[tr.obj].first_mask, depth) for tr in trackers]
            else:
                res = [tr.skip() for tr in trackers] if rgb is None else track_all(trackers, rgb, depth)
            dt = (time.perf_counter() - t0) / len(trackers)
            img = rgb
            for k, (tr, r, out) in enumerate(zip(trackers, res, outs, strict=True)):
                obj = inp.objects[tr.obj]
                out.write_pose(stem, r.T_cam_obj)
                out.log_frame(_log_row(i, stem, r, dt))
                score = r.score if r.score is not None else (0.0 if r.predicted else 1.0)
                results[k].append(BopResult(inp.scene_id, inp.im_id(i), obj.obj_id, score, r.T_cam_obj[:3, :3],
                                            r.T_cam_obj[:3, 3], dt))
                frames_out[k].append((r.state, dt))
                if (overlay or video) and rgb is not None:
                    name = f"{obj.name} " if len(trackers) > 1 else ""
                    img = draw_pose(img, r.T_cam_obj, inp.K, bounds[k], r.state.value,
                                    f"{stem} {name}{r.state.value}{' (predicted)' if r.predicted else ''}", k)
                if on_frame is not None:
                    on_frame(i, r, tr)
            if (overlay or video) and rgb is not None:
                if overlay:
                    write_image_atomic(overlay_out.path("overlay", stem=stem), img)
                if video:
                    writer = writer or cv2.VideoWriter(str(overlay_out.path("video")), cv2.VideoWriter_fourcc(*"mp4v"),
                                                       30.0, (img.shape[1], img.shape[0]))
                    writer.write(img[..., ::-1])
    finally:
        summaries = []
        for out, rs, fr in zip(outs, results, frames_out, strict=True):
            out.close_log()
            if rs:  # what was tracked stays readable when a run stops early
                out.write_bop_results(rs)
                summaries.append(summarize(inp, fr, time.perf_counter() - t_all))
                out.write_summary(summaries[-1])
        if writer is not None:
            writer.release()
    return summaries


def summarize(inp: TrackInput, frames: list[tuple[TrackState, float]], wall: float) -> dict:
    """fps over the tracked frames (registration excluded), per state, and the registration time."""
    tracked = frames[1:]
    per_state = {}
    for s in TrackState:
        ts = [dt for st, dt in tracked if st == s]
        if ts:
            per_state[s.value] = {"frames": len(ts), "fps": round(len(ts) / sum(ts), 2)}
    track_s = sum(dt for _, dt in tracked)
    return {"sequence": inp.name, "frames": len(frames), "of": len(inp), "register_s": round(frames[0][1], 3),
            "fps": round(len(tracked) / track_s, 2) if tracked and track_s > 0 else None, "per_state": per_state,
            "wall_s": round(wall, 2)}


def detect_first_masks(cfg: DictConfig, inp: TrackInput, est: PoseEstimator) -> None:
    """mask=auto: the first frame's mask of each object from the bundle's detector (the segmenter with no
    prior), in place; one-line errors for a bundle without a segmenter and for a frame where it finds
    nothing confident. A given mask is kept."""
    todo = [k for k, o in enumerate(inp.objects) if o.first_mask is None]
    if not todo:
        return
    if est.segmenter is None:
        raise RgbtrackError(f"mask=auto: {cfg.bundle} holds no segmenter to find the object (train one with "
                            "python -m rgbtrack.train model=segmenter, export it with segmenter=RUNDIR, or give mask=)")
    rgb = inp.rgb(0)
    for k in todo:
        obj = inp.objects[k]
        tracker = make_mask_tracker("learned", segmenter=est.segmenter, object_name=est.objects[k].name,
                                    diameter=est.objects[k].diameter, bundle=str(cfg.bundle),
                                    learned=plain(cfg.mask_tracker.learned))
        mask, conf = tracker.detect(rgb)
        th = value(cfg.thresholds, "min_confidence", float)
        if not mask.any() or conf < th:
            raise RgbtrackError(f"{inp.name} frame {inp.stems[0]}: mask=auto found no confident {obj.name} (confidence "
                                f"{conf:.2f} < {th}); give the first frame's mask with mask=FILE")
        obj.first_mask = mask
        log.info("%s frame %s: mask=auto found %s (%d px, confidence %.2f)", inp.name, inp.stems[0], obj.name,
                 int(mask.sum()), conf)


def recover_scale(cfg: DictConfig, inp: TrackInput, est: PoseEstimator) -> tuple[PoseEstimator, ScaleRecord | None]:
    """Rescale the mesh by the factor found on the first frame (cfg.scale.mode), re-using the renderer."""
    mode = str(cfg.scale.mode)
    if mode not in SCALE_MODES:
        raise ConfigError(f"scale.mode: must be one of {', '.join(SCALE_MODES)}, got {mode!r}")
    if mode == "none":
        return est, None
    reg = registrar(cfg, est, str(cfg.mode))
    obs = Observation(inp.rgb(0), inp.K, mask=inp.first_mask, source=f"{inp.name} frame {inp.stems[0]}")
    if mode == "depth":
        depth = inp.depth(0)
        if depth is None:
            raise RgbtrackError(f"{inp.name}: scale.mode=depth needs a first-frame depth image (depth/)")
        with_depth = Observation(obs.rgb, obs.K, mask=obs.mask, depth=depth, source=obs.source)
        # the paper's search where the mode keeps Algorithm 1; else one registration and the depths' ratio
        search = scale_binary_search if reg.settings.method == "binary_search" else scale_from_depth
        s = search(reg, with_depth, 0).scale
    elif mode == "distance":
        if cfg.scale.distance is None:
            raise ConfigError("scale.distance: scale.mode=distance needs scale.distance=METRES")
        s = scale_from_distance(reg, obs, 0, value(cfg.scale, "distance", float)).scale
    else:
        if cfg.scale.diameter is None:
            raise ConfigError("scale.diameter: scale.mode=size needs scale.diameter=METRES")
        s = scale_from_size(est.objects[0].diameter, value(cfg.scale, "diameter", float))
    return build_estimator(cfg, inp, scale=s, renderer=est.renderer), ScaleRecord(mode=mode, recovered_scale=float(s))


def run(cfg: DictConfig) -> dict:
    """Track ``cfg.seq`` with ``cfg.bundle`` into ``cfg.out`` (refused when it holds files, unless
    ``cfg.overwrite``); -> the summary. Several objects are tracked together, each into ``OUT/<name>/`` (its
    own ob_in_cam/, log and summary; overlays in OUT); -> {name: summary}."""
    mode = str(cfg.mode)
    use_depth = _mode(mode)["depth"]  # checked before the bundle and the mesh are loaded
    inp = open_input(cfg.seq, units=str(cfg.units), obj_id=value(cfg, "obj_id", int), mesh=cfg.mesh, mask=cfg.mask,
                     cam_K=cfg.cam_K)
    if len(inp.objects) > 1 and str(cfg.scale.mode) != "none":
        raise ConfigError(f"scale.mode: recovers one object's scale; {inp.name} has {len(inp.objects)} objects")
    est = build_estimator(cfg, inp)
    detect_first_masks(cfg, inp, est)
    est, scale = recover_scale(cfg, inp, est)
    log.info("%s: %d object(s), networks in %s", inp.name, len(inp.objects), est.refiner.precision)
    trackers = [build_tracker(cfg, inp, est, mode, k) for k in range(len(inp.objects))]  # its errors first
    several = len(inp.objects) > 1
    root = TrackOutput.create(Path(cfg.out), overwrite=value(cfg, "overwrite", bool), poses=not several)
    if scale is not None:
        root.write_scale(scale)
    outs = [TrackOutput.create(root.root / o.name) for o in inp.objects] if several else [root]
    summaries = run_objects(trackers, inp, outs, use_depth, value(cfg, "overlay", bool), value(cfg, "video", bool),
                            value(cfg, "progress", bool), overlay_out=root)
    return {o.name: s for o, s in zip(inp.objects, summaries, strict=True)} if several else summaries[0]
