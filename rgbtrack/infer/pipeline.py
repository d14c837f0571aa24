"""A tracking run: a sequence in, the tracker's output folder out (``rgbtrack.data.layouts.TrackOutput``).

``python -m rgbtrack.track`` is a thin loop (``run``) over the public ``rgbtrack.Tracker``
(``rgbtrack.infer.session``); scripts build estimators and trackers from a composed track config with
``rgbtrack.infer.build.build_estimator`` / ``Tracker(cfg, est, K)`` and call ``run_sequence`` themselves. The mode
(``mode=rgbtrack|paper|no_recovery``) is a config group, conf/track/mode/*.yaml: its settings are already in
the config.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

import cv2
from omegaconf import DictConfig
from tqdm import tqdm

from rgbtrack.config import value
from rgbtrack.data.io import write_image_atomic
from rgbtrack.data.layouts import BopResult, ScaleRecord, TrackOutput
from rgbtrack.errors import ConfigError, RgbtrackError
from rgbtrack.infer.build import build_estimator, detect_mask, registrar
from rgbtrack.infer.estimator import Observation, PoseEstimator
from rgbtrack.infer.overlay import draw_pose
from rgbtrack.infer.scale import scale_binary_search, scale_from_depth, scale_from_distance, scale_from_size
from rgbtrack.infer.session import Tracker
from rgbtrack.infer.sources import TrackInput, open_input
from rgbtrack.infer.state import TrackState
from rgbtrack.infer.tracker import FrameResult, ObjectTracker

log = logging.getLogger("rgbtrack.track")

SCALE_MODES = ("none", "depth", "distance", "size")


def _log_row(i: int, stem: str, res: FrameResult, dt: float) -> dict:
    chk = res.check
    return {"frame": i, "im_id": stem, "state": res.state.value, "predicted": int(res.predicted),
            "score": "" if res.score is None else f"{res.score:.4f}", "mask_area": res.mask_area,
            "center_px": "" if chk is None or chk.center_px is None else f"{chk.center_px:.1f}",
            "area_gap": "" if chk is None or chk.area_gap is None else f"{chk.area_gap:.3f}",
            "energy": "" if res.energy is None else f"{res.energy:.4f}", "refiner": int(res.refiner),
            "reasons": "" if chk is None else "|".join(chk.reasons), "area_depth": int(res.area_depth),
            "rotation_switch": int(res.rotation_switch), "seconds": f"{dt:.4f}",
            "times": ";".join(f"{k}={v:.4f}" for k, v in res.times.items())}


def run_sequence(tracker, inp: TrackInput, out: TrackOutput, overlay: bool = False, video: bool = False,
                 progress: bool = True, on_frame: Callable[[int, FrameResult, ObjectTracker], None] | None = None
                 ) -> dict:
    """Track the one object of ``tracker`` (``rgbtrack.Tracker``) through every frame of ``inp`` into
    ``out``; -> the summary (also summary.json). See ``run_objects``."""
    return run_objects(tracker, inp, [out], overlay, video, progress, on_frame)[0]


def run_objects(tracker, inp: TrackInput, outs: list[TrackOutput], overlay: bool = False, video: bool = False,
                progress: bool = True, on_frame: Callable[[int, FrameResult, ObjectTracker], None] | None = None,
                overlay_out: TrackOutput | None = None) -> list[dict]:
    """Track every frame of ``inp`` with ``tracker`` (``rgbtrack.Tracker``: its objects are inp.objects),
    each object into its own output folder; -> their summaries (also each folder's summary.json).

    A loop over ``Tracker.start`` / ``step``: the objects' network steps of a frame run as one batch. Each
    frame's poses and log rows are written as they are tracked, so an interrupted run leaves what it did. A
    frame that cannot be read is a frame with no observation (``Tracker.skip``: the filter's prediction,
    flagged in the log) and a warning naming the file. Overlays draw every object into ``overlay_out``
    (default: the first folder). on_frame(i, FrameResult, ObjectTracker): called after each frame and object.
    """
    overlay_out = overlay_out or outs[0]
    models = tracker.est.objects
    bounds = [m.mesh.bounds + m.offset for m in models]  # the boxes in the user's mesh frames
    results, frames_out = [[] for _ in models], [[] for _ in models]
    writer = None
    t_all = time.perf_counter()
    try:
        for i in tqdm(range(len(inp)), desc=f"track {inp.name}", unit="frame", disable=not progress):
            stem = inp.stems[i]
            try:
                rgb = inp.rgb(i)
            except (ValueError, FileNotFoundError) as e:
                if i == 0:
                    raise
                log.warning("%s; frame %s has no observation, reporting the filter's prediction", e, stem)
                rgb = None
            t0 = time.perf_counter()
            if i == 0:
                masks = [o.first_mask for o in inp.objects]
                out = tracker.start(rgb, masks[0] if tracker.single else masks)
            else:
                out = tracker.skip() if rgb is None else tracker.step(rgb)
            res = [r.details for r in ([out] if tracker.single else out)]
            dt = (time.perf_counter() - t0) / len(models)
            img = rgb
            for k, (r, o) in enumerate(zip(res, outs, strict=True)):
                obj = inp.objects[k]
                o.write_pose(stem, r.T_cam_obj)
                o.log_frame(_log_row(i, stem, r, dt))
                score = r.score if r.score is not None else (0.0 if r.predicted else 1.0)
                results[k].append(BopResult(inp.scene_id, inp.im_id(i), obj.obj_id, score, r.T_cam_obj[:3, :3],
                                            r.T_cam_obj[:3, 3], dt))
                frames_out[k].append((r.state, dt))
                if (overlay or video) and rgb is not None:
                    name = f"{obj.name} " if len(models) > 1 else ""
                    img = draw_pose(img, r.T_cam_obj, inp.K, bounds[k], r.state.value,
                                    f"{stem} {name}{r.state.value}{' (predicted)' if r.predicted else ''}", k)
                if on_frame is not None:
                    on_frame(i, r, tracker.multi.trackers[k])
            if (overlay or video) and rgb is not None:
                if overlay:
                    write_image_atomic(overlay_out.path("overlay", stem=stem), img)
                if video:
                    writer = writer or cv2.VideoWriter(str(overlay_out.path("video")), cv2.VideoWriter_fourcc(*"mp4v"),
                                                       30.0, (img.shape[1], img.shape[0]))
                    writer.write(img[..., ::-1])
    finally:
        summaries = []
        for o, rs, fr in zip(outs, results, frames_out, strict=True):
            o.close_log()
            if rs:  # what was tracked stays readable when a run stops early
                o.write_bop_results(rs)
                summaries.append(summarize(inp, fr, time.perf_counter() - t_all))
                o.write_summary(summaries[-1])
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


def recover_scale(cfg: DictConfig, inp: TrackInput, est: PoseEstimator) -> tuple[PoseEstimator, ScaleRecord | None]:
    """Rescale the mesh by the factor found on the first frame (cfg.scale.mode), re-using the renderer."""
    mode = str(cfg.scale.mode)
    if mode not in SCALE_MODES:
        raise ConfigError(f"scale.mode: must be one of {', '.join(SCALE_MODES)}, got {mode!r}")
    if mode == "none":
        return est, None
    reg = registrar(cfg, est)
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
    return build_estimator(cfg, inp.objects, scale=s, renderer=est.renderer), ScaleRecord(mode=mode,
                                                                                          recovered_scale=float(s))


def run(cfg: DictConfig) -> dict:
    """Track ``cfg.seq`` with ``cfg.bundle`` into ``cfg.out`` (refused when it holds files, unless
    ``cfg.overwrite``); -> the summary. Several objects are tracked together, each into ``OUT/<name>/`` (its
    own ob_in_cam/, log and summary; overlays in OUT); -> {name: summary}."""
    inp = open_input(cfg.seq, units=str(cfg.units), obj_id=value(cfg, "obj_id", int), mesh=cfg.mesh, mask=cfg.mask,
                     cam_K=cfg.cam_K)
    several = len(inp.objects) > 1
    if several and str(cfg.scale.mode) != "none":
        raise ConfigError(f"scale.mode: recovers one object's scale; {inp.name} has {len(inp.objects)} objects")
    est = build_estimator(cfg, inp.objects)
    if any(o.first_mask is None for o in inp.objects):  # mask=auto: the bundle's detector
        rgb = inp.rgb(0)
        for k, o in enumerate(inp.objects):
            if o.first_mask is None:
                o.first_mask = detect_mask(cfg, est, rgb, k, f"{inp.name} frame {inp.stems[0]}")
                log.info("%s frame %s: mask=auto found %s (%d px)", inp.name, inp.stems[0], o.name,
                         int(o.first_mask.sum()))
    est, scale = recover_scale(cfg, inp, est)
    tracker = Tracker(cfg, est, inp.K, single=not several)
    tracker.prepare(inp.objects[0].first_mask.shape)  # its errors before any output is written
    log.info("%s: %d object(s), networks in %s", inp.name, len(inp.objects), est.refiner.precision)
    root = TrackOutput.create(Path(cfg.out), overwrite=value(cfg, "overwrite", bool), poses=not several)
    if scale is not None:
        root.write_scale(scale)
    outs = [TrackOutput.create(root.root / o.name) for o in inp.objects] if several else [root]
    summaries = run_objects(tracker, inp, outs, value(cfg, "overlay", bool), value(cfg, "video", bool),
                            value(cfg, "progress", bool), overlay_out=root)
    return {o.name: s for o, s in zip(inp.objects, summaries, strict=True)} if several else summaries[0]
