"""``python -m rgbtrack.track seq=DIR bundle=FILE out=OUTDIR [units=...] [mode=...]``: track one object.

Writes OUT/ob_in_cam/%06d.txt (4x4 T_cam_obj, metres, the mesh's own frame; with scale recovery, the
mesh scaled by the factor in OUT/scale.json), OUT/results_bop.csv,
OUT/track_log.csv (state, score and the loss tests per frame), OUT/summary.json, and on request overlay
PNGs / an mp4. Frames without a trusted pose still get the filter's prediction (flagged in the log).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from rgbtrack.cli import CONF_DIR, fail
from rgbtrack.data.demo_layout import write_pose
from rgbtrack.data.io import write_bytes_atomic, write_image_atomic, write_json_atomic
from rgbtrack.data.mesh import MeshError, load_object
from rgbtrack.infer.estimator import PoseEstimator
from rgbtrack.infer.kalman import PoseKalman
from rgbtrack.infer.mask_tracker import MaskTrackerError, make_mask_tracker
from rgbtrack.infer.overlay import draw_pose
from rgbtrack.infer.register import RegisterSettings, Registrar, RegistrationError
from rgbtrack.infer.sources import TrackInput, open_input
from rgbtrack.infer.state import LossThresholds, TrackState
from rgbtrack.infer.tracker import Tracker, TrackSettings
from rgbtrack.models.bundle import BundleError

log = logging.getLogger("rgbtrack.track")

# What each mode changes: the refiner's observed input, recovery on/off, and whether depth is read.
MODES = {
    "rgbtrack": {"input": "zero", "recovery": True, "depth": False},
    "last_depth": {"input": "last_depth", "recovery": True, "depth": False},
    "no_recovery": {"input": "zero", "recovery": False, "depth": False},
    "depth": {"input": "zero", "recovery": True, "depth": True},
}


def _node(cfg: DictConfig, key: str) -> dict:
    return OmegaConf.to_container(cfg[key], resolve=True)


def build_estimator(cfg: DictConfig, inp: TrackInput) -> PoseEstimator:
    obj = load_object(inp.mesh_path, units=inp.units)
    return PoseEstimator.from_bundle(cfg.bundle, [obj], renderer=cfg.renderer.backend, device=cfg.device,
                                     untrained=bool(cfg.untrained))


def build_tracker(cfg: DictConfig, inp: TrackInput, estimator: PoseEstimator, mode: str) -> Tracker:
    """A tracker for object 0 of ``estimator`` set up by the track config and a mode (``MODES``)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
    m = MODES[mode]
    settings = TrackSettings(**_node(cfg, "track"), input=m["input"], recovery=m["recovery"])
    mt_cfg = _node(cfg, "mask_tracker")
    mask_tracker = make_mask_tracker(mt_cfg.pop("kind"), **mt_cfg) if settings.recovery else None
    return Tracker(estimator, 0, inp.K, inp.first_mask.shape, registrar=Registrar(estimator,
                   RegisterSettings(**_node(cfg, "register"))), mask_tracker=mask_tracker,
                   kalman=PoseKalman(**_node(cfg, "kalman")), thresholds=LossThresholds(**_node(cfg, "thresholds")),
                   settings=settings)


LOG_FIELDS = ["frame", "im_id", "state", "predicted", "score", "mask_area", "center_px", "area_gap", "reasons",
              "seconds"]


def run_sequence(tracker: Tracker, inp: TrackInput, out: Path, use_depth: bool, overlay: bool = False,
                 video: bool = False, progress: bool = True, on_frame=None) -> dict:
    """Track every frame of ``inp``, writing the outputs under ``out``; -> the summary (also summary.json).

    on_frame(i, FrameResult, tracker): called after each frame (e.g. to collect results for evaluation).
    """
    if use_depth and inp.depth(0) is None:
        raise FileNotFoundError(f"{inp.name}: mode=depth needs depth images (depth/ folder)")
    (out / "ob_in_cam").mkdir(parents=True, exist_ok=True)
    bounds = tracker.model.mesh.bounds + tracker.model.offset  # the box in the user's mesh frame
    rows, bop_rows, frames_out = [], [], []
    writer = None
    t_all = time.perf_counter()
    for i in tqdm(range(len(inp)), desc=f"track {inp.name}", unit="frame", disable=not progress):
        rgb = inp.rgb(i)
        depth = inp.depth(i) if use_depth else None
        t0 = time.perf_counter()
        res = tracker.register(rgb, inp.first_mask, depth) if i == 0 else tracker.track(rgb, depth)
        dt = time.perf_counter() - t0
        write_pose(out / "ob_in_cam" / f"{i:06d}.txt", res.T_cam_obj)
        chk = res.check
        rows.append({"frame": i, "im_id": inp.frame_ids[i], "state": res.state.value, "predicted": int(res.predicted),
                     "score": "" if res.score is None else f"{res.score:.4f}", "mask_area": res.mask_area,
                     "center_px": "" if chk is None or chk.center_px is None else f"{chk.center_px:.1f}",
                     "area_gap": "" if chk is None or chk.area_gap is None else f"{chk.area_gap:.3f}",
                     "reasons": "" if chk is None else "|".join(chk.reasons), "seconds": f"{dt:.4f}",
                     **{f"t_{k}": f"{v:.4f}" for k, v in res.times.items()}})
        R, t = res.T_cam_obj[:3, :3], res.T_cam_obj[:3, 3] * 1000.0
        bop_rows.append(f"{inp.scene_id},{inp.frame_ids[i]},{inp.obj_id},"
                        f"{res.score if res.score is not None else (0.0 if res.predicted else 1.0):.4f},"
                        f"{' '.join(f'{x:.6f}' for x in R.ravel())},{' '.join(f'{x:.3f}' for x in t)},{dt:.4f}")
        if overlay or video:
            img = draw_pose(rgb, res.T_cam_obj, inp.K, bounds, res.state.value,
                            f"{i} {res.state.value}{' (predicted)' if res.predicted else ''}")
            if overlay:
                write_image_atomic(out / "overlay" / f"{i:06d}.png", img)
            if video:
                writer = writer or _video_writer(out / "overlay.mp4", img.shape)
                writer.write(img[..., ::-1])
        frames_out.append((res.state, dt))
        if on_frame is not None:
            on_frame(i, res, tracker)
    wall = time.perf_counter() - t_all
    if writer is not None:
        writer.release()
    _write_csv(out / "track_log.csv", rows)
    write_bytes_atomic(out / "results_bop.csv",
                       ("scene_id,im_id,obj_id,score,R,t,time\n" + "\n".join(bop_rows) + "\n").encode())
    summary = _summary(inp, frames_out, wall)
    write_json_atomic(out / "summary.json", summary)
    return summary


def _summary(inp: TrackInput, frames: list[tuple[TrackState, float]], wall: float) -> dict:
    """fps over the tracked frames (registration excluded), per state, and the registration time."""
    tracked = frames[1:]
    per_state = {}
    for s in TrackState:
        ts = [dt for st, dt in tracked if st == s]
        if ts:
            per_state[s.value] = {"frames": len(ts), "fps": round(len(ts) / sum(ts), 2)}
    track_s = sum(dt for _, dt in tracked)
    return {"sequence": inp.name, "frames": len(frames), "register_s": round(frames[0][1], 3),
            "fps": round(len(tracked) / track_s, 2) if tracked else None, "per_state": per_state,
            "wall_s": round(wall, 2)}


def _write_csv(path: Path, rows: list[dict]) -> None:
    fields = LOG_FIELDS + sorted({k for r in rows for k in r} - set(LOG_FIELDS))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fields)
    w.writeheader()
    w.writerows(rows)
    write_bytes_atomic(path, buf.getvalue().encode())


def _video_writer(path: Path, shape):
    import cv2

    return cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (shape[1], shape[0]))


def recover_scale(cfg: DictConfig, inp: TrackInput, est: PoseEstimator) -> tuple[PoseEstimator, dict | None]:
    """Rescale the mesh by the factor found on the first frame (cfg.scale.mode), re-using the renderer."""
    mode = cfg.scale.mode
    if mode == "none":
        return est, None
    from rgbtrack.infer.estimator import Observation
    from rgbtrack.infer.scale import scale_binary_search, scale_from_distance, scale_from_size

    reg = Registrar(est, RegisterSettings(**_node(cfg, "register")))
    obs = Observation(inp.rgb(0), inp.K, mask=inp.first_mask, source=f"{inp.name} frame 0")
    if mode == "depth":
        depth = inp.depth(0)
        if depth is None:
            raise FileNotFoundError(f"{inp.name}: scale.mode=depth needs a first-frame depth image (depth/)")
        with_depth = Observation(obs.rgb, obs.K, mask=obs.mask, depth=depth, source=obs.source)
        s = scale_binary_search(reg, with_depth, 0).scale
    elif mode == "distance":
        if cfg.scale.distance is None:
            raise ValueError("scale.mode=distance needs scale.distance=METRES")
        s = scale_from_distance(reg, obs, 0, float(cfg.scale.distance)).scale
    elif mode == "size":
        if cfg.scale.diameter is None:
            raise ValueError("scale.mode=size needs scale.diameter=METRES")
        s = scale_from_size(est.objects[0].diameter, float(cfg.scale.diameter))
    else:
        raise ValueError(f"scale.mode must be none, depth, distance or size, got {mode!r}")
    obj = load_object(inp.mesh_path, units=inp.units, scale=s)
    est = PoseEstimator.from_bundle(cfg.bundle, [obj], renderer=est.renderer, device=cfg.device,
                                    untrained=bool(cfg.untrained))
    return est, {"mode": mode, "recovered_scale": s}


def run(cfg: DictConfig) -> dict:
    inp = open_input(cfg.seq, units=cfg.units, obj_id=int(cfg.obj_id), mesh=cfg.mesh)
    est, scale = recover_scale(cfg, inp, build_estimator(cfg, inp))
    if scale is not None:
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
        write_json_atomic(Path(cfg.out) / "scale.json", scale)
    tracker = build_tracker(cfg, inp, est, cfg.mode)
    return run_sequence(tracker, inp, Path(cfg.out), MODES[cfg.mode]["depth"], bool(cfg.overlay),
                        bool(cfg.video), bool(cfg.progress))


@hydra.main(config_path=CONF_DIR, config_name="track", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        print(json.dumps(run(cfg)))
    except (FileNotFoundError, ValueError, BundleError, MeshError, MaskTrackerError, RegistrationError) as e:
        fail("track", e)


if __name__ == "__main__":
    main()
