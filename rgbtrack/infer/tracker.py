"""The RGBTrack tracker: register on the first frame, then refine from frame to frame without depth, and
recover when the 2D mask tracker and the Kalman filter say the pose is lost (paper sections 4-5).

Per frame (``track``): the filter predicts the pose; the 2D mask tracker finds the object's mask in the
image on its own (with ``mask_prior``, the prediction's silhouette is where it looks first); while
TRACKING the refiner updates the pose with zero observed xyz and the loss tests compare it with the mask
(``rgbtrack.infer.state``).
LOST (nothing seen) reports the filter's prediction; RECOVERING re-registers from ~20 hypotheses around
the prediction and accepts the best only if it passes the same tests.

Poses in and out are T_cam_obj of the user's mesh frame in metres (``ObjectModel`` recentres meshes; the
tracker undoes it); inside, poses are of the centred mesh.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rgbtrack.config import yaml_defaults
from rgbtrack.data.objects import ObjectModel
from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.camera import backproject
from rgbtrack.geometry.se3 import inv_T, make_T, rotation_angle
from rgbtrack.infer.contour import ColorHistograms, ContourRefiner
from rgbtrack.infer.estimator import Observation, PoseEstimator, mask_stats
from rgbtrack.infer.features import FeatureRefiner
from rgbtrack.infer.kalman import PoseKalman
from rgbtrack.infer.mask_tracker import MaskTracker
from rgbtrack.infer.register import Registrar
from rgbtrack.infer.state import FrameCheck, LossThresholds, TrackState, TrackStateMachine, check_frame
from rgbtrack.render.templates import ContourModel

INPUT_MODES = ("zero", "last_depth")


_DEFAULTS = yaml_defaults("track.yaml", "track")  # conf/track.yaml is where the defaults live


@dataclass
class TrackSettings:
    """iterations: refine iterations per tracked frame (paper 1); start: refine from the filter's
    "prediction" or the "last" pose; input: "zero" observed xyz (RGBTrack) or "last_depth" (the paper's
    ablation: the last pose's rendered depth stands in for the observed depth); recovery: run the mask
    tracker, loss tests and re-registration (off = plain frame-to-frame refinement);
    recovery_hypotheses / recovery_iterations / recovery_depth_rounds: the re-registration around the
    prediction (depth rounds: see ``Registrar.depth_rounds``); recovery_depth: where the recovery hypotheses
    start, at the "prediction"'s depth (the paper) or at the depth the reappeared "mask"'s area implies;
    score_frames: also score each tracked pose (one more network pass per frame); theta1_ref: theta1 measures
    from the refined pose's projected centre ("estimate", the paper's test) or the filter's ("prediction",
    which never sees a refined pose drift); mask_prior: the 2D tracker searches where the predicted pose's
    silhouette is (its mask then leans on the pose it should check); max_coast_frames: after
    this many frames on the filter alone its velocity is dropped (the pose holds still); coast_z_damping: the
    factor on the filter's depth velocity per frame it coasts (1 = constant velocity);
    area_depth: fuse the depth the mask's area implies into the filter, as a range measurement of relative
    std ``area_std``, on frames where the mask is the object's whole silhouette (see ``area_distance``);
    area_jump: how far log(mask area / rendered area) may move from its last trusted value in one frame
    (the allowance grows with the square root of the frames since; a faster change is occlusion, not motion);
    output: the pose reported and refined from, the network's "refined" pose or the "filtered" one;
    rotation_check_every: every this many tracked frames (0 = never), re-score the pose against
    ``recovery_hypotheses - 1`` grid rotations more than 30 deg away, each refined at its translation, and
    take one that passes the loss tests and scores ``rotation_check_margin`` higher (a wrong rotation with a
    right silhouette passes every loss test)."""

    iterations: int = _DEFAULTS["iterations"]
    start: str = _DEFAULTS["start"]
    input: str = "zero"  # input and recovery are what python -m rgbtrack.track's mode= sets
    recovery: bool = True
    recovery_hypotheses: int = _DEFAULTS["recovery_hypotheses"]
    recovery_iterations: int = _DEFAULTS["recovery_iterations"]
    recovery_depth_rounds: int = _DEFAULTS["recovery_depth_rounds"]
    score_frames: bool = _DEFAULTS["score_frames"]
    theta1_ref: str = _DEFAULTS["theta1_ref"]
    mask_prior: bool = _DEFAULTS["mask_prior"]
    max_coast_frames: int = _DEFAULTS["max_coast_frames"]
    coast_z_damping: float = _DEFAULTS["coast_z_damping"]
    recovery_depth: str = _DEFAULTS["recovery_depth"]
    area_depth: bool = _DEFAULTS["area_depth"]
    area_std: float = _DEFAULTS["area_std"]
    area_jump: float = _DEFAULTS["area_jump"]
    output: str = _DEFAULTS["output"]
    rotation_check_every: int = _DEFAULTS["rotation_check_every"]
    rotation_check_margin: float = _DEFAULTS["rotation_check_margin"]

    def __post_init__(self):
        if self.input not in INPUT_MODES:
            raise ValueError(f"track input must be one of {list(INPUT_MODES)}, got {self.input!r}")
        if self.start not in ("prediction", "last"):
            raise ValueError(f"track start must be 'prediction' or 'last', got {self.start!r}")
        if self.iterations < 1:
            raise ValueError(f"track iterations must be >= 1, got {self.iterations}")
        if not 0.0 <= self.coast_z_damping <= 1.0:
            raise ValueError(f"track coast_z_damping must be in [0, 1], got {self.coast_z_damping}")
        for key, allowed in [("theta1_ref", ("estimate", "prediction")), ("recovery_depth", ("prediction", "mask")),
                             ("output", ("refined", "filtered"))]:
            if getattr(self, key) not in allowed:
                raise ValueError(f"track {key} must be one of {list(allowed)}, got {getattr(self, key)!r}")
        for key in ("area_std", "area_jump"):
            if not getattr(self, key) > 0:
                raise ValueError(f"track {key} must be > 0, got {getattr(self, key)}")
        if self.rotation_check_every < 0:
            raise ValueError(f"track rotation_check_every must be >= 0, got {self.rotation_check_every}")


@dataclass
class FrameResult:
    """What the tracker reports for one frame.

    T_cam_obj: (4, 4) in the user's mesh frame, metres; state: after this frame; score: the scorer's
    logit when it ran (registration, recovery, score_frames), else None; predicted: the pose is the
    filter's prediction (no trusted measurement this frame); check: the loss tests; mask_area: pixels
    of the 2D tracker's mask; refined: (4, 4) the pose the loss tests judged (the refined or recovered pose,
    user's mesh frame), None when none was; times: seconds per stage.
    """

    T_cam_obj: np.ndarray
    state: TrackState
    score: float | None = None
    predicted: bool = False
    check: FrameCheck | None = None
    mask_area: int = 0
    area_depth: bool = False
    rotation_switch: bool = False
    refined: np.ndarray | None = None
    times: dict[str, float] = field(default_factory=dict)


class _Timer:
    def __init__(self):
        self.times: dict[str, float] = {}

    def __call__(self, stage: str, t0: float) -> float:
        t = time.perf_counter()
        self.times[stage] = self.times.get(stage, 0.0) + t - t0
        return t


class Tracker:
    """Tracks one object of a shared ``PoseEstimator`` (several trackers may share one; see ``track_all``).

    Args:
        estimator: networks + renderer; ``obj`` indexes its objects.
        K: (3, 3) intrinsics; image_size: (H, W) every frame must have.
        registrar: first-frame registration (its settings choose the search).
        mask_tracker: the 2D tracker (needed when settings.recovery).
        kalman: the filter; thresholds: the loss tests.
        contour, contour_model: the contour step (``rgbtrack.infer.contour``) and the object's viewpoint
            model, run after the refiner on the registered, tracked and recovered poses; None: off.
        features: the feature step (``rgbtrack.infer.features``), run there before the contour step; None: off.
    """

    def __init__(self, estimator: PoseEstimator, obj: int, K: np.ndarray, image_size: tuple[int, int],
                 registrar: Registrar | None = None, mask_tracker: MaskTracker | None = None,
                 kalman: PoseKalman | None = None, thresholds: LossThresholds | None = None,
                 settings: TrackSettings | None = None, contour: ContourRefiner | None = None,
                 contour_model: ContourModel | None = None, features: FeatureRefiner | None = None):
        if (contour is None) != (contour_model is None):
            raise ValueError("the contour step needs its refiner and the object's contour model")
        self.contour, self.contour_model, self.features = contour, contour_model, features
        self.est = estimator
        self.obj = obj
        self.model: ObjectModel = estimator.objects[obj]
        self.K = np.asarray(K, np.float64)
        self.hw = tuple(image_size)
        self.registrar = registrar or Registrar(estimator)
        self.last_registration = None  # the first frame's Registration (its pool of hypotheses, trials ...)
        self.settings = settings or TrackSettings()
        if self.settings.recovery and mask_tracker is None:
            raise ValueError("recovery needs a 2D mask tracker")
        self.mask_tracker = mask_tracker
        self.kf = kalman or PoseKalman()
        self.th = thresholds or LossThresholds()
        self.sm = TrackStateMachine()
        self._T_user_centred = inv_T(self.model.T_centred_user)
        self.reset()

    def reset(self) -> None:
        """Forget the object: the next frame must be registered again."""
        self.T: np.ndarray | None = None
        self.last_mask: np.ndarray | None = None  # the 2D tracker's mask of the last frame
        self._coasting = 0  # frames in a row reported from the filter alone
        self._area_ref: tuple[float, int] | None = None  # (log(mask area / rendered area), frame) last trusted
        self._histograms: ColorHistograms | None = None  # the contour step's colours of this sequence
        self.frame = 0

    @property
    def registered(self) -> bool:
        return self.T is not None

    def _obs(self, rgb, mask=None, depth=None) -> Observation:
        obs = Observation(rgb, self.K, mask=mask, depth=depth, source=f"frame {self.frame}")
        if obs.hw != self.hw:
            raise RgbtrackError(f"frame {self.frame}: image is {obs.hw[1]}x{obs.hw[0]} but the tracker was set up "
                             f"for {self.hw[1]}x{self.hw[0]} (intrinsics of another resolution?)")
        return obs

    def _result(self, T, state, **kw) -> FrameResult:
        return FrameResult(T_cam_obj=T @ self.model.T_centred_user, state=state, **kw)

    # ---- registration ----------------------------------------------------------------------------------

    def register(self, rgb: np.ndarray, mask: np.ndarray, depth: np.ndarray | None = None) -> FrameResult:
        """Pose from an image and the object's mask (depth: the "+ depth" initialisation)."""
        timer, t0 = _Timer(), time.perf_counter()
        obs = self._obs(rgb, np.asarray(mask, bool), depth)
        reg = self.last_registration = self.registrar(obs, self.obj)
        t = timer("register", t0)
        self._histograms = None
        self.T = self.geometric_steps(obs, reg.T_cam_obj, obs.mask, timer)
        t = time.perf_counter()
        self.kf.reset(self.T)
        self.sm.reset()
        self._area_ref = None
        if self.mask_tracker is not None:
            self.mask_tracker.init(obs.rgb, obs.mask)
            self.last_mask = obs.mask
            timer("mask_tracker", t)
        self.frame += 1
        return self._result(self.T, self.sm.state, score=reg.score, mask_area=mask_stats(obs.mask).area,
                            times=timer.times)

    # ---- tracking --------------------------------------------------------------------------------------

    def track(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> FrameResult:
        """The pose in the next frame (register first)."""
        return track_all([self], rgb, depth)[0]

    def skip(self) -> FrameResult:
        """A frame without a usable image (a file that cannot be decoded): nothing is observed, as in a
        blank frame, so the loss tests see an empty mask and the filter's prediction is reported."""
        if not self.registered:
            raise RuntimeError("skip() before register(): the first frame needs a mask")
        timer, t = _Timer(), time.perf_counter()
        T_pred = self.kf.predict()
        check, state = None, self.sm.state
        if self.settings.recovery:
            check = check_frame(0, None, None, None, self.th)
            state = self.sm.after_track(check) if state == TrackState.TRACKING else self.sm.when_lost(check)
            self.last_mask = None
        self._coast(T_pred)
        self.T = T_pred
        self.frame += 1
        timer("filter", t)
        return self._result(T_pred, state, predicted=True, check=check, times=timer.times)

    def _coast(self, T_pred: np.ndarray) -> None:
        """One more frame reported from the filter alone: its depth velocity is damped (coast_z_damping),
        since extrapolating z through hidden frames is what sends an RGB-only tracker's depth away."""
        self._coasting += 1
        self.kf.damp_velocity((1.0, 1.0, self.settings.coast_z_damping))
        if self._coasting >= self.settings.max_coast_frames:
            # Constant velocity is a guess that gets worse every frame: stop extrapolating.
            self.kf.reset(T_pred)

    def _begin(self, obs: Observation, timer: _Timer):
        """Predict, run the 2D tracker; -> (start pose of the refinement or None, prediction, mask stats)."""
        if not self.registered:
            raise RuntimeError("track() before register(): the first frame needs a mask")
        t = time.perf_counter()
        T_pred = self.kf.predict()
        t = timer("filter", t)
        ms, pred_centre, prior = None, None, None
        # The prediction's silhouette is rendered only where something uses it: the 2D tracker's search prior
        # (mask_prior; otherwise the 2D tracker stays independent of the pose it checks) or theta1's reference.
        if self.settings.recovery:
            if self.settings.mask_prior or self.settings.theta1_ref == "prediction":
                sil_pred = self.est.silhouettes(obs, self.obj, T_pred[None])
                pred_centre = sil_pred.centre[0]
                prior = sil_pred.image_mask(0, self.hw) if self.settings.mask_prior else None
                t = timer("render", t)
            self.last_mask = self.mask_tracker.step(obs.rgb, prior=prior)
            ms = mask_stats(self.last_mask)
            timer("mask_tracker", t)
        start = None
        if self.sm.state == TrackState.TRACKING:
            start = T_pred if self.settings.start == "prediction" else self.T
        return start, T_pred, pred_centre, ms

    def geometric_steps(self, obs: Observation, T: np.ndarray, mask: np.ndarray | None,
                        timer: _Timer | None = None) -> np.ndarray:
        """Pose T (4, 4) after the steps that need no training, each when it is on: the feature step, then the
        contour step. The contour step's colour histograms read ``mask`` (the 2D tracker's, when confident) or
        else the pose's silhouette, and are kept for the next frame. timer: gets "features" and "contour"."""
        if self.features is not None:
            t = time.perf_counter()
            T = self.features.refine(obs.rgb, obs.K, self.obj, self.model.radius, T).T_cam_obj
            if timer is not None:
                timer("features", t)
        if self.contour is None:
            return T
        t = time.perf_counter()
        res = self.contour.refine(obs.rgb, obs.K, self.contour_model, T, self._histograms, mask)
        self._histograms = res.histograms
        if timer is not None:
            timer("contour", t)
        return res.T_cam_obj

    def _sure_mask(self) -> np.ndarray | None:
        """The 2D tracker's mask of this frame where it is confident enough to read colours from, else None."""
        if self.last_mask is None or not self.last_mask.any():
            return None
        conf = self._confidence()
        return self.last_mask if conf is None or conf >= self.th.min_confidence else None

    def _refine_obs(self, obs: Observation) -> Observation:
        """The observation the refiner sees: "last_depth" puts the last pose's rendered depth in it."""
        if self.settings.input == "zero":
            return obs
        ren = self.est.renderer.render_poses(self.obj, self.T[None], obs.K, self.hw[1], self.hw[0])
        return Observation(obs.rgb, obs.K, mask=obs.mask, depth=ren.depth[0], source=obs.source)

    def _check(self, obs: Observation, T: np.ndarray, ms, pred_centre: np.ndarray | None) -> FrameCheck:
        """The loss tests of pose T against the 2D tracker's mask; theta1 measures from T's own projected
        centre, or from ``pred_centre`` when given (the filter's prediction, theta1_ref "prediction")."""
        sil = self.est.silhouettes(obs, self.obj, T[None])
        pred_centre = sil.centre[0] if pred_centre is None else pred_centre
        dist_3d = None
        if obs.depth is not None and ms.area:
            d = obs.depth[self.last_mask & (obs.depth > 0.001)]
            if len(d):
                c = backproject(ms.centre[None], np.array([np.median(d)]), obs.K)[0]
                dist_3d = float(np.linalg.norm(T[:3, 3] - c))
        self._render_area = float(sil.area[0])
        return check_frame(ms.area, ms.centre, pred_centre, self._render_area, self.th, dist_3d, self._confidence())

    def _confidence(self) -> float | None:
        """The 2D tracker's confidence in its last mask (None for trackers that report none)."""
        return None if self.mask_tracker is None else self.mask_tracker.confidence

    def _clear_of_border(self, ms) -> bool:
        """The mask's box stays off the image border (its area is then the whole visible silhouette)."""
        H, W = self.hw
        return ms.box is not None and ms.box[0] > 1 and ms.box[1] > 1 and ms.box[2] < W - 2 and ms.box[3] < H - 2

    def _area_consistent(self, q: float) -> bool:
        """Whether q = log(mask area / rendered area) is within reach of its last trusted value; if so it
        becomes the trusted value. Depth errors change q slowly; an occluder entering (or the 2D tracker
        losing part of the object) changes it faster than the allowance, which grows with the square root of
        the frames since the last trusted one (the depth error's own random walk)."""
        if self._area_ref is not None:
            q_ref, frame = self._area_ref
            if abs(q - q_ref) > self.settings.area_jump * np.sqrt(self.frame - frame):
                return False
        self._area_ref = (q, self.frame)
        return True

    def area_distance(self, T: np.ndarray, ms, render_area: float, max_gap: float | None = 0.25) -> float | None:
        """The distance from the camera at which pose T's render would cover the mask's area (area ~ 1/d^2),
        or None where the mask cannot be taken for the object's whole silhouette: cut by the image border,
        more than ``max_gap`` (relative) from the render's area (None: any gap, for recovery, where the pose
        is in doubt), or shrunk or grown faster than motion allows (``_area_consistent``). A mask it trusts
        becomes the reference the next frames are compared with."""
        if ms.area <= 0 or render_area <= 0 or not self._clear_of_border(ms):
            return None
        q = float(np.log(ms.area / render_area))
        if (max_gap is not None and abs(q) > np.log1p(max_gap)) or not self._area_consistent(q):
            return None
        return float(np.linalg.norm(T[:3, 3])) * float(np.exp(-0.5 * q))

    def _rotation_check(self, obs: Observation, T: np.ndarray, ms) -> tuple[np.ndarray, float, bool]:
        """Score pose T (4, 4) against grid rotations more than 30 deg from it, refined at its translation;
        -> (the pose to keep, its score, whether it is an alternative)."""
        n = self.settings.recovery_hypotheses
        R_grid = self.registrar.grid(self.obj)
        far = np.flatnonzero(rotation_angle(R_grid, T[:3, :3]) > np.deg2rad(30.0))
        pick = far[np.linspace(0, len(far) - 1, min(n - 1, len(far))).round().astype(int)]
        hyps = make_T(np.concatenate([T[None, :3, :3], R_grid[pick]]), np.broadcast_to(T[:3, 3], (len(pick) + 1, 3)))
        with_mask = Observation(obs.rgb, obs.K, mask=self.last_mask, source=obs.source)
        T_h, scores = self.registrar.refine_score(with_mask, self.obj, hyps, self.settings.recovery_iterations)
        for i in np.argsort(-scores):
            if i == 0 or scores[i] < scores[0] + self.settings.rotation_check_margin:
                break
            if rotation_angle(T_h[i, :3, :3], T_h[0, :3, :3]) > np.deg2rad(30.0) and self._check(
                    obs, T_h[i], ms, None).ok:
                return T_h[i], float(scores[i]), True
        return T, float(scores[0]), False

    def _finish(self, obs: Observation, T_ref: np.ndarray | None, T_pred: np.ndarray, pred_centre, ms,
                timer: _Timer) -> FrameResult:
        """Loss tests, state change, recovery; -> the frame's result."""
        t = time.perf_counter()
        score = None
        if not self.settings.recovery:
            self.kf.update(T_ref)
            self.T = T_ref
            if self.settings.score_frames:
                score = float(self.est.score(obs, self.obj, T_ref[None])[0])
            timer("networks", t)
            self.frame += 1
            return self._result(self.T, self.sm.state, score=score, times=timer.times)
        if self.sm.state == TrackState.TRACKING:
            check = self._check(obs, T_ref, ms, pred_centre if self.settings.theta1_ref == "prediction" else None)
            state = self.sm.after_track(check)
        else:
            # only visibility matters here
            check = check_frame(ms.area, ms.centre, pred_centre, None, self.th, confidence=self._confidence())
            state = self.sm.when_lost(check)
        t = timer("checks", t)
        T_out, predicted, fused, switched = T_pred, True, False, False
        judged = T_ref  # the tracked pose the loss tests judged (None unless TRACKING before this frame)
        if state == TrackState.TRACKING:
            every = self.settings.rotation_check_every
            if every and self.frame % every == 0:
                T_ref, score, switched = self._rotation_check(obs, T_ref, ms)
                t = timer("rotation_check", t)
            if switched:
                self.kf.reset(T_ref)
            else:
                self.kf.update(T_ref)
                # the area's trusted ratio is kept up to date either way: recovery's depth tests rely on it
                d = self.area_distance(T_ref, ms, self._render_area)
                if d is not None and self.settings.area_depth:
                    self.kf.update_range(d, self.settings.area_std * d)
                    fused = True
            T_out, predicted = (self.kf.pose if self.settings.output == "filtered" else T_ref), False
            if self.settings.score_frames and score is None:
                score = float(self.est.score(obs, self.obj, T_ref[None])[0])
                timer("networks", t)
        elif state == TrackState.RECOVERING:
            T_rec, score = self.recover(obs, T_pred, ms)
            T_rec = self.geometric_steps(obs, T_rec, self._sure_mask())
            check = self._check(obs, T_rec, ms, None)
            judged = T_rec
            state = self.sm.after_recovery(check)
            timer("recovery", t)
            if state == TrackState.TRACKING:
                T_out, predicted = T_rec, False
                self.kf.reset(T_rec)
                if self._area_ref is not None and self._area_ref[1] == self.frame and self._render_area > 0:
                    # recovery trusted this mask for depth: its ratio to the recovered pose's render is the new one
                    self._area_ref = (float(np.log(ms.area / self._render_area)), self.frame)
        if predicted:
            self._coast(T_pred)
        else:
            self._coasting = 0
        self.T = T_out
        self.frame += 1
        return self._result(T_out, state, score=score, predicted=predicted, check=check, mask_area=ms.area,
                            area_depth=fused, rotation_switch=switched, times=timer.times,
                            refined=None if judged is None else judged @ self.model.T_centred_user)

    def recovery_hypotheses(self, obs: Observation, T_pred: np.ndarray, ms, z: float | None = None,
                            around_prediction: bool = True) -> np.ndarray:
        """~``recovery_hypotheses`` poses at the mask centre and depth z (default the prediction's): the
        predicted rotation, the grid rotations nearest to it, and an even spread over the rest of the grid;
        ``around_prediction`` False: the predicted rotation and an even spread over the whole grid."""
        n = self.settings.recovery_hypotheses
        R_grid = self.registrar.grid(self.obj)
        cos = np.einsum("nij,ij->n", R_grid, T_pred[:3, :3])  # trace(R_pred^T R_i): larger = closer
        near = np.argsort(-cos)[: (n - 1) // 2] if around_prediction else np.zeros(0, int)
        rest = np.setdiff1d(np.arange(len(R_grid)), near)
        spread = rest[np.linspace(0, len(rest) - 1, n - 1 - len(near)).round().astype(int)]
        R = np.concatenate([T_pred[None, :3, :3], R_grid[near], R_grid[spread]])
        z = float(np.clip(T_pred[2, 3] if z is None else z, *self.registrar.settings.z_range))
        t = backproject(ms.centre[None], np.array([z]), obs.K)[0]
        return make_T(R, np.broadcast_to(t, (len(R), 3)))

    def recover(self, obs: Observation, T_pred: np.ndarray, ms) -> tuple[np.ndarray, float]:
        """Re-register around the prediction: refine and score the recovery hypotheses, then, where the
        reappeared mask is the object's whole silhouette (``area_distance`` against the prediction's render),
        start them at the depth its area implies (recovery_depth "mask") and let the area correct their depth
        as registration does (the prediction's z drifts while tracking is bad); -> (best, score).

        A mask the 2D tracker found anywhere in the image (``MaskTracker.detected``: the object reappeared, or
        entered the frame) starts a re-registration from that mask alone: rotations spread over the whole
        grid, at the depth its area implies where it can (else the prediction's), not a search around a
        prediction that went stale while the object was away. (The template matcher's candidates in their
        place measured worse: docs/results.md#registration-from-silhouette-candidates.)"""
        it = self.settings.recovery_iterations
        with_mask = Observation(obs.rgb, obs.K, mask=self.last_mask, source=obs.source)
        s = self.settings
        whole = False
        z = None
        if self.mask_tracker is not None and self.mask_tracker.detected:
            d = self.area_distance(T_pred, ms, float(self.est.silhouettes(obs, self.obj, T_pred[None]).area[0]),
                                   max_gap=None)
            if d is not None:
                z = T_pred[2, 3] * d / float(np.linalg.norm(T_pred[:3, 3]))
            hyps = self.recovery_hypotheses(obs, T_pred, ms, z, around_prediction=False)
            T, scores = self.registrar.refine_score(with_mask, self.obj, hyps, it)
            i = int(np.argmax(scores))
            return T[i], float(scores[i])
        if s.recovery_depth == "mask" or s.recovery_depth_rounds:
            d = self.area_distance(T_pred, ms, float(self.est.silhouettes(obs, self.obj, T_pred[None]).area[0]),
                                   max_gap=None)
            whole = d is not None
            if whole and s.recovery_depth == "mask":
                z = T_pred[2, 3] * d / float(np.linalg.norm(T_pred[:3, 3]))
        T, scores = self.registrar.refine_score(with_mask, self.obj, self.recovery_hypotheses(obs, T_pred, ms, z), it)
        if not whole or not s.recovery_depth_rounds:
            i = int(np.argmax(scores))  # a mask cut by the border or by an occluder says little about depth
            return T[i], float(scores[i])
        reg = self.registrar.depth_rounds(with_mask, self.obj, T, scores, s.recovery_depth_rounds, it)
        return reg.T_cam_obj, reg.score


def track_all(trackers: list[Tracker], rgb: np.ndarray, depth: np.ndarray | None = None) -> list[FrameResult]:
    """One frame for several trackers sharing an estimator: their refinements run as one network batch."""
    timers = [_Timer() for _ in trackers]
    begun = []
    for tr, timer in zip(trackers, timers, strict=True):
        obs = tr._obs(rgb, depth=depth)
        begun.append((obs, *tr._begin(obs, timer)))
    jobs = [(tr._refine_obs(b[0]), tr.obj, b[1][None]) for tr, b in zip(trackers, begun, strict=True)
            if b[1] is not None]
    t = time.perf_counter()
    s = trackers[0].settings
    xyz = True if s.input == "last_depth" else None
    refined = iter(trackers[0].est.refine_many(jobs, s.iterations, observed_xyz=xyz) if jobs else [])
    dt = (time.perf_counter() - t) / max(1, len(jobs))
    results = []
    for tr, timer, (obs, start, T_pred, pred_centre, ms) in zip(trackers, timers, begun, strict=True):
        T_ref = None
        if start is not None:
            T_ref = next(refined)[0]
            timer.times["networks"] = timer.times.get("networks", 0.0) + dt
            T_ref = tr.geometric_steps(obs, T_ref, tr._sure_mask(), timer)
        results.append(tr._finish(obs, T_ref, T_pred, pred_centre, ms, timer))
    return results
