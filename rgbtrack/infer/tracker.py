"""The RGBTrack tracker: register on the first frame, then follow the object without depth, and recover when
the 2D mask tracker and the loss tests say the pose is lost (paper sections 4-5).

Per frame and object (``ObjectTracker``; ``MultiTracker.step`` runs one frame for one object or several):

1. the filter predicts the pose; the 2D tracker (the bundle's segmenter) finds the object's mask on its own;
2. while TRACKING, the contour step (no training) aligns the prediction with the image's colour edges;
   the refiner's network step runs only when needed (``refiner: on_demand``): when the contour energy rises
   above its running level or the pose disagrees with the mask; then the feature and contour steps follow
   it, and the pose of lower contour energy is kept (``refiner: always`` runs it every frame, as the paper);
3. the loss tests compare the pose with the independent mask (theta1, theta2), the mask's confidence and
   the contour energy (``rgbtrack.infer.state``); the filter fuses the pose and the mask-area depth
   (``rgbtrack.infer.depth_cue``);
4. LOST reports the filter's prediction; RECOVERING re-registers around it (``rgbtrack.infer.recovery``)
   and accepts the result only if it passes the same tests. A mask on which ``reject_after`` recoveries
   in a row fail the contour-energy test is one the object's model cannot explain: the 2D tracker is told
   (``MaskTracker.reject``), and the learned one looks elsewhere.

Poses in and out are T_cam_obj of the user's mesh frame in metres (``ObjectModel`` recentres meshes; the
tracker undoes it); inside, poses are of the centred mesh.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from rgbtrack.config import Configurable
from rgbtrack.data.objects import ObjectModel
from rgbtrack.errors import RgbtrackError
from rgbtrack.infer.contour import ColorHistograms, ContourRefiner, ContourResult
from rgbtrack.infer.depth_cue import AreaDepthCue
from rgbtrack.infer.estimator import MaskStats, Observation, PoseEstimator, mask_stats
from rgbtrack.infer.features import FeatureRefiner
from rgbtrack.infer.kalman import PoseKalman
from rgbtrack.infer.mask_tracker import MaskTracker
from rgbtrack.infer.recovery import Recovery
from rgbtrack.infer.register import Registrar
from rgbtrack.infer.state import FrameCheck, LossThresholds, TrackState, TrackStateMachine, check_frame
from rgbtrack.render.templates import ContourModel

_CHOICES = {"start": ("prediction", "last"), "refiner": ("always", "on_demand"),
            "theta1_ref": ("estimate", "prediction")}


@dataclass
class TrackSettings(Configurable):
    """The ``track`` node of conf/track.yaml (its comments say what each key does); the mode files
    (conf/track/mode/*.yaml) change some of them."""

    CONF: ClassVar[tuple[str, str]] = ("track.yaml", "track")

    recovery: bool
    iterations: int
    start: str
    refiner: str
    energy_rise: float
    energy_rate: float
    recovery_hypotheses: int
    recovery_iterations: int
    recovery_keep: int | None
    reject_after: int
    score_frames: bool
    theta1_ref: str
    max_coast_frames: int
    coast_z_damping: float
    area_depth: bool
    area_std: float
    area_jump: float
    rotation_check_every: int
    rotation_check_margin: float

    def __post_init__(self):
        for key, allowed in _CHOICES.items():
            if getattr(self, key) not in allowed:
                raise ValueError(f"track {key} must be one of {list(allowed)}, got {getattr(self, key)!r}")
        if self.iterations < 1:
            raise ValueError(f"track iterations must be >= 1, got {self.iterations}")
        if not 0.0 <= self.coast_z_damping <= 1.0:
            raise ValueError(f"track coast_z_damping must be in [0, 1], got {self.coast_z_damping}")
        for key in ("area_std", "area_jump", "energy_rise"):
            if not getattr(self, key) > 0:
                raise ValueError(f"track {key} must be > 0, got {getattr(self, key)}")
        if not 0 < self.energy_rate <= 1:
            raise ValueError(f"track energy_rate must be in (0, 1], got {self.energy_rate}")
        if self.reject_after < 0:
            raise ValueError(f"track reject_after must be >= 0, got {self.reject_after}")
        if self.rotation_check_every < 0:
            raise ValueError(f"track rotation_check_every must be >= 0, got {self.rotation_check_every}")


@dataclass
class FrameResult:
    """What the tracker reports for one frame and object.

    T_cam_obj: (4, 4) in the user's mesh frame, metres; state: after this frame; score: the scorer's logit
    when it ran (registration, recovery, score_frames), else None; predicted: the pose is the filter's
    prediction (no trusted measurement this frame); check: the loss tests; mask_area: pixels of the 2D
    tracker's mask; confidence: its confidence (None for trackers that report none); area_depth: the mask's
    area depth was fused; rotation_switch: the rotation check replaced the pose; refiner: the network step
    ran; energy: the contour energy of the judged pose; refined: (4, 4) the pose the loss tests judged (user's
    mesh frame), None when none was; times: seconds per stage.
    """

    T_cam_obj: np.ndarray
    state: TrackState
    score: float | None = None
    predicted: bool = False
    check: FrameCheck | None = None
    mask_area: int = 0
    confidence: float | None = None
    area_depth: bool = False
    rotation_switch: bool = False
    refiner: bool = False
    energy: float | None = None
    refined: np.ndarray | None = None
    times: dict[str, float] = field(default_factory=dict)


class _Timer:
    def __init__(self):
        self.times: dict[str, float] = {}

    def __call__(self, stage: str, t0: float) -> float:
        t = time.perf_counter()
        self.times[stage] = self.times.get(stage, 0.0) + t - t0
        return t


@dataclass
class _Geometry:
    """A pose after the steps that need no training, with the contour step's result (None when off)."""

    T: np.ndarray
    contour: ContourResult | None

    @property
    def energy(self) -> float | None:
        return None if self.contour is None else float(self.contour.energy)


@dataclass
class _Pending:
    """One object's frame between the per-object stages and the shared network batch."""

    obs: Observation
    timer: _Timer
    T_pred: np.ndarray
    start: np.ndarray | None  # where the refinement starts (TRACKING only)
    ms: MaskStats | None
    pred_centre: np.ndarray | None
    fast: _Geometry | None = None  # on_demand: the contour step from the start ...
    fast_check: tuple[FrameCheck, float] | None = None  # ... and its loss tests
    needs_refiner: bool = False


class ObjectTracker:
    """Tracks one object of a shared ``PoseEstimator`` (``MultiTracker`` runs several on one frame).

    Args:
        estimator: networks + renderer; ``obj`` indexes its objects.
        K: (3, 3) intrinsics; image_size: (H, W) every frame must have.
        registrar: first-frame registration; recovery: re-registration and the rotation check.
        mask_tracker: the 2D tracker (needed when settings.recovery).
        kalman: the filter; thresholds: the loss tests; settings: ``TrackSettings``.
        contour, contour_model: the contour step and the object's viewpoint model; None: off.
        features: the feature step, run before the contour step after the network; None: off.
        depth_cue: the mask-area depth (None: no area depth is fused).
    """

    def __init__(self, estimator: PoseEstimator, obj: int, K: np.ndarray, image_size: tuple[int, int],
                 registrar: Registrar, recovery: Recovery, mask_tracker: MaskTracker | None, kalman: PoseKalman,
                 thresholds: LossThresholds, settings: TrackSettings, contour: ContourRefiner | None = None,
                 contour_model: ContourModel | None = None, features: FeatureRefiner | None = None,
                 depth_cue: AreaDepthCue | None = None):
        if (contour is None) != (contour_model is None):
            raise ValueError("the contour step needs its refiner and the object's contour model")
        if settings.recovery and mask_tracker is None:
            raise ValueError("recovery needs a 2D mask tracker")
        if settings.refiner == "on_demand" and contour is None:
            raise ValueError("track refiner=on_demand needs the contour step (contour.use=true)")
        self.est, self.obj = estimator, obj
        self.model: ObjectModel = estimator.objects[obj]
        self.K = np.asarray(K, np.float64)
        self.hw = tuple(image_size)
        self.registrar, self.recovery, self.mask_tracker = registrar, recovery, mask_tracker
        self.kf, self.th, self.settings = kalman, thresholds, settings
        self.contour, self.contour_model, self.features = contour, contour_model, features
        self.depth_cue = depth_cue
        self.sm = TrackStateMachine()
        self.last_registration = None  # the first frame's Registration (its pool of hypotheses, trials ...)
        self.reset()

    def reset(self) -> None:
        """Forget the object: the next frame must be registered again."""
        self.T: np.ndarray | None = None
        self.last_mask: np.ndarray | None = None  # the 2D tracker's mask of the last frame
        self._coasting = 0  # frames in a row reported from the filter alone
        self._histograms: ColorHistograms | None = None  # the contour step's colours of this sequence
        self._energy: float | None = None  # the contour energy's running level while tracking
        self._failed = 0  # recoveries in a row whose pose failed the contour-energy test
        if self.depth_cue is not None:
            self.depth_cue.reset()
        self.frame = 0

    @property
    def registered(self) -> bool:
        return self.T is not None

    def observation(self, rgb: np.ndarray, mask: np.ndarray | None = None) -> Observation:
        obs = Observation(rgb, self.K, mask=mask, source=f"frame {self.frame}")
        if obs.hw != self.hw:
            raise RgbtrackError(f"frame {self.frame}: image is {obs.hw[1]}x{obs.hw[0]} but the tracker was set up "
                                f"for {self.hw[1]}x{self.hw[0]} (intrinsics of another resolution?)")
        return obs

    def _result(self, T, state, **kw) -> FrameResult:
        return FrameResult(T_cam_obj=T @ self.model.T_centred_user, state=state, **kw)

    def _confidence(self) -> float | None:
        """The 2D tracker's confidence in its last mask (None for trackers that report none)."""
        return None if self.mask_tracker is None else self.mask_tracker.confidence

    def _sure_mask(self) -> np.ndarray | None:
        """The 2D tracker's mask of this frame where it is confident enough to read colours from, else None."""
        if self.last_mask is None or not self.last_mask.any():
            return None
        conf = self._confidence()
        return self.last_mask if conf is None or conf >= self.th.min_confidence else None

    # ---- registration ----------------------------------------------------------------------------------

    def register(self, rgb: np.ndarray, mask: np.ndarray) -> FrameResult:
        """Pose from an image and the object's mask (H, W) bool."""
        timer, t0 = _Timer(), time.perf_counter()
        obs = self.observation(rgb, np.asarray(mask, bool))
        reg = self.last_registration = self.registrar(obs, self.obj)
        timer("register", t0)
        self._histograms = None
        g = self._commit(self.geometric_steps(obs, reg.T_cam_obj, obs.mask, timer))
        self.T, self._energy = g.T, g.energy
        t = time.perf_counter()
        self.kf.reset(self.T)
        self.sm.reset()
        if self.depth_cue is not None:
            self.depth_cue.reset()
        if self.mask_tracker is not None:
            self.mask_tracker.init(obs.rgb, obs.mask)
            self.last_mask = obs.mask
            timer("mask_tracker", t)
        self.frame += 1
        return self._result(self.T, self.sm.state, score=reg.score, mask_area=mask_stats(obs.mask).area,
                            energy=g.energy, times=timer.times)

    # ---- the steps that need no training ---------------------------------------------------------------

    def geometric_steps(self, obs: Observation, T: np.ndarray, mask: np.ndarray | None,
                        timer: _Timer | None = None, features: bool = True) -> _Geometry:
        """Pose T (4, 4) after the feature step (when on and ``features``) and the contour step (when on).
        The contour step's colour histograms read ``mask`` (the 2D tracker's, when confident) or else the
        pose's silhouette; ``_commit`` keeps them for the next frame. timer: gets "features" and "contour"."""
        if features and self.features is not None:
            t = time.perf_counter()
            T = self.features.refine(obs.rgb, obs.K, self.obj, self.model.radius, T).T_cam_obj
            if timer is not None:
                timer("features", t)
        if self.contour is None:
            return _Geometry(T, None)
        t = time.perf_counter()
        res = self.contour.refine(obs.rgb, obs.K, self.contour_model, T, self._histograms, mask)
        if timer is not None:
            timer("contour", t)
        return _Geometry(res.T_cam_obj, res)

    def _commit(self, g: _Geometry) -> _Geometry:
        """Keep the chosen pose's colour histograms for the next frame."""
        if g.contour is not None:
            self._histograms = g.contour.histograms
        return g

    # ---- tracking --------------------------------------------------------------------------------------

    def track(self, rgb: np.ndarray) -> FrameResult:
        """The pose in the next frame (register first): ``MultiTracker.step`` for this object alone."""
        return MultiTracker([self]).step(rgb)[0]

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

    def begin(self, rgb: np.ndarray) -> _Pending:
        """Predict, run the 2D tracker and, with the refiner on demand, the contour step from the start;
        -> the frame's pending state (``needs_refiner``: the network step should run from ``start``)."""
        if not self.registered:
            raise RuntimeError("track() before register(): the first frame needs a mask")
        timer, t = _Timer(), time.perf_counter()
        obs = self.observation(rgb)
        T_pred = self.kf.predict()
        t = timer("filter", t)
        ms, pred_centre = None, None
        if self.settings.recovery:
            if self.settings.theta1_ref == "prediction":
                pred_centre = self.est.silhouettes(obs, self.obj, T_pred[None]).centre[0]
                t = timer("render", t)
            self.last_mask = self.mask_tracker.step(obs.rgb)
            ms = mask_stats(self.last_mask)
            timer("mask_tracker", t)
        p = _Pending(obs, timer, T_pred, None, ms, pred_centre)
        if self.sm.state != TrackState.TRACKING:
            return p
        p.start = T_pred if self.settings.start == "prediction" else self.T
        p.needs_refiner = True
        if self.settings.refiner == "on_demand":
            p.fast = self.geometric_steps(obs, p.start, self._sure_mask(), timer, features=False)
            p.needs_refiner = not self._fast_ok(p)
        return p

    def _fast_ok(self, p: _Pending) -> bool:
        """Whether the contour step alone tracked this frame: its energy within ``energy_rise`` of the
        running level and, with a mask, the loss tests passed."""
        e = p.fast.energy
        if self._energy is None or not np.isfinite(e) or e > self._energy * (1.0 + self.settings.energy_rise):
            return False
        if not self.settings.recovery:
            return True
        t = time.perf_counter()
        p.fast_check = self._check(p.obs, p.fast.T, p.ms, p.fast.energy, p.pred_centre)
        p.timer("checks", t)
        return p.fast_check[0].ok

    def _check(self, obs: Observation, T: np.ndarray, ms: MaskStats, energy: float | None,
               pred_centre: np.ndarray | None = None) -> tuple[FrameCheck, float]:
        """The loss tests of pose T (4, 4) against the 2D tracker's mask; theta1 measures from T's own
        projected centre, or from ``pred_centre`` when given. -> (check, T's rendered area in px)."""
        sil = self.est.silhouettes(obs, self.obj, T[None])
        centre = sil.centre[0] if pred_centre is None else pred_centre
        area = float(sil.area[0])
        return check_frame(ms.area, ms.centre, centre, area, self.th, self._confidence(), energy), area

    def finish(self, p: _Pending, T_net: np.ndarray | None) -> FrameResult:
        """Loss tests, state change, filter, recovery for a begun frame; ``T_net`` (4, 4): the network
        step's pose when it ran. -> the frame's result."""
        obs, timer, ms, T_pred = p.obs, p.timer, p.ms, p.T_pred
        g = None
        if p.start is not None:
            g = p.fast
            if T_net is not None:
                slow = self.geometric_steps(obs, T_net, self._sure_mask(), timer)
                if g is None or slow.energy is None or not (g.energy <= slow.energy):
                    g = slow
            self._commit(g)
        t = time.perf_counter()
        score = None
        if not self.settings.recovery:
            self.kf.update(g.T)
            self.T = g.T
            if self.settings.score_frames:
                score = float(self.est.score(obs, self.obj, g.T[None])[0])
            timer("networks", t)
            self.frame += 1
            return self._result(self.T, self.sm.state, score=score, refiner=T_net is not None, energy=g.energy,
                                times=timer.times)
        conf = self._confidence()
        render_area = 0.0
        if self.sm.state == TrackState.TRACKING:
            done = g is p.fast and p.fast_check is not None
            check, render_area = p.fast_check if done else self._check(obs, g.T, ms, g.energy, p.pred_centre)
            state = self.sm.after_track(check)
        else:
            # only visibility matters here
            check = check_frame(ms.area, ms.centre, p.pred_centre, None, self.th, conf)
            state = self.sm.when_lost(check)
        t = timer("checks", t)
        T_out, predicted, fused, switched = T_pred, True, False, False
        judged = None if g is None else g.T  # the pose the loss tests judged
        energy = None if g is None else g.energy
        if state == TrackState.TRACKING:
            T_ref = g.T
            every = self.settings.rotation_check_every
            if every and self.frame % every == 0:
                T_ref, score, switched = self.recovery.rotation_check(
                    self._with_mask(obs), self.obj, T_ref, lambda T: self._check(obs, T, ms, None)[0].ok)
                t = timer("rotation_check", t)
            if switched:
                self.kf.reset(T_ref)
            else:
                self.kf.update(T_ref)
                # the area's trusted ratio is kept up to date either way: recovery's depth tests rely on it
                d = None if self.depth_cue is None else self.depth_cue.distance(T_ref, ms, render_area, self.frame)
                if d is not None and self.settings.area_depth:
                    self.kf.update_range(d, self.settings.area_std * d)
                    fused = True
                if energy is not None and np.isfinite(energy):
                    r = self.settings.energy_rate
                    self._energy = energy if self._energy is None else (1 - r) * self._energy + r * energy
            T_out, predicted = T_ref, False
            if self.settings.score_frames and score is None:
                score = float(self.est.score(obs, self.obj, T_ref[None])[0])
                timer("networks", t)
        elif state == TrackState.RECOVERING:
            T_rec, score = self._recover(obs, T_pred, ms)
            rec = self._commit(self.geometric_steps(obs, T_rec, self._sure_mask()))
            check, render_area = self._check(obs, rec.T, ms, rec.energy)
            judged, energy = rec.T, rec.energy
            state = self.sm.after_recovery(check)
            timer("recovery", t)
            # A recovered pose whose contour finds no support in the image (the energy test) is one the mask
            # cannot be explained by; one that fails only the mask tests may be the object under an occluder
            # or merged with a neighbour.
            unexplained = state != TrackState.TRACKING and "contour_energy" in check.reasons
            self._failed = self._failed + 1 if unexplained else 0
            if self.settings.reject_after and self._failed >= self.settings.reject_after:
                # the object's model fits this mask in no pose: the 2D tracker follows something else
                self.mask_tracker.reject(self.last_mask)
                self._failed = 0
            if state == TrackState.TRACKING:
                T_out, predicted = rec.T, False
                self.kf.reset(rec.T)
                self._energy = rec.energy
                if self.depth_cue is not None:
                    self.depth_cue.rebase(ms, render_area, self.frame)
        if state == TrackState.LOST:
            self._failed = 0  # failures in a row on one mask, not across a stretch without one
        if predicted:
            self._coast(T_pred)
        else:
            self._coasting = 0
        self.T = T_out
        self.frame += 1
        return self._result(T_out, state, score=score, predicted=predicted, check=check, mask_area=ms.area,
                            confidence=conf, area_depth=fused, rotation_switch=switched, refiner=T_net is not None,
                            energy=energy, times=timer.times,
                            refined=None if judged is None else judged @ self.model.T_centred_user)

    def _with_mask(self, obs: Observation) -> Observation:
        return Observation(obs.rgb, obs.K, mask=self.last_mask, source=obs.source)

    def _recover(self, obs: Observation, T_pred: np.ndarray, ms: MaskStats) -> tuple[np.ndarray, float]:
        """Re-register around the prediction (``Recovery.recover``). A mask the 2D tracker found afresh in
        the whole frame (``MaskTracker.detected``) starts from that mask alone, at the depth its area implies
        where it is the object's whole silhouette (else the prediction's)."""
        detected = bool(getattr(self.mask_tracker, "detected", False))
        z = None
        if detected and self.depth_cue is not None:
            area = float(self.est.silhouettes(obs, self.obj, T_pred[None]).area[0])
            d = self.depth_cue.distance(T_pred, ms, area, self.frame, max_gap=None)
            if d is not None:
                z = T_pred[2, 3] * d / float(np.linalg.norm(T_pred[:3, 3]))
        return self.recovery.recover(self._with_mask(obs), self.obj, T_pred, z, detected)


class MultiTracker:
    """One frame for one object or several sharing an estimator: their network steps run as one batch.

    ``start(rgb, masks)`` registers every object, ``step(rgb)`` tracks them, ``skip()`` reports a frame
    without an image; each returns one ``FrameResult`` per tracker, in order."""

    def __init__(self, trackers: list[ObjectTracker]):
        if not trackers or len({id(t.est) for t in trackers}) != 1:
            raise ValueError("a MultiTracker needs one or more trackers sharing one estimator")
        self.trackers = trackers
        self.est = trackers[0].est

    def start(self, rgb: np.ndarray, masks: list[np.ndarray]) -> list[FrameResult]:
        if len(masks) != len(self.trackers):
            raise ValueError(f"start needs one mask per object ({len(self.trackers)}), got {len(masks)}")
        return [tr.register(rgb, m) for tr, m in zip(self.trackers, masks, strict=True)]

    def step(self, rgb: np.ndarray) -> list[FrameResult]:
        pending = [tr.begin(rgb) for tr in self.trackers]
        jobs = [(p.obs, tr.obj, p.start[None]) for tr, p in zip(self.trackers, pending, strict=True)
                if p.needs_refiner]
        t = time.perf_counter()
        refined = iter(self.est.refine_many(jobs, self.trackers[0].settings.iterations) if jobs else [])
        dt = (time.perf_counter() - t) / max(1, len(jobs))
        results = []
        for tr, p in zip(self.trackers, pending, strict=True):
            T_net = None
            if p.needs_refiner:
                T_net = next(refined)[0]
                p.timer.times["networks"] = p.timer.times.get("networks", 0.0) + dt
            results.append(tr.finish(p, T_net))
        return results

    def skip(self) -> list[FrameResult]:
        return [tr.skip() for tr in self.trackers]
