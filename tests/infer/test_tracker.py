"""The tracker on a rendered sequence: following it, losing it on blank frames and recovering."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rgbtrack.cli import SHIPPED_BUNDLE, compose
from rgbtrack.data.bop import BopDataset
from rgbtrack.errors import ConfigError, RgbtrackError
from rgbtrack.geometry.pose_error import adds
from rgbtrack.infer.build import build_tracker
from rgbtrack.infer.depth_cue import AreaDepthCue
from rgbtrack.infer.estimator import MaskStats, Observation, PoseEstimator, mask_stats
from rgbtrack.infer.mask_tracker import MaskTracker
from rgbtrack.infer.register import Registrar, Registration
from rgbtrack.infer.state import TrackState
from rgbtrack.infer.tracker import MultiTracker, ObjectTracker, TrackSettings
from tests.infer.conftest import gt_centred, rot_err_deg


class _Replay(Registrar):
    """A default registrar whose first-frame registration is one computed beforehand (registration has its own
    tests; each run of it here would cost seconds)."""

    def __init__(self, estimator, registration: Registration):
        super().__init__(estimator)
        self.registration = registration

    def __call__(self, obs, obj, method=None):
        return copy.deepcopy(self.registration)


@pytest.fixture(scope="module")
def first_registration(estimator, box_seq):
    """The trained estimator's default registration of frame 0 (what ObjectTracker.register computes)."""
    return Registrar(estimator)(Observation(box_seq.rgb(0), box_seq.K, mask=box_seq.mask(0)), 0)


# The tracker's own mechanics, without the steps that need no training (they have their own tests below)
PLAIN = ["contour.use=false", "features.use=false", "track.refiner=always", "mask_tracker.kind=color"]


def _tracker(est, seq, registration=None, *overrides: str, plain: bool = True) -> ObjectTracker:
    """A tracker of the box as python -m rgbtrack.track builds it, with track config ``overrides``;
    ``registration``: frame 0's, computed beforehand (None: computed by register)."""
    cfg = compose("track", [f"bundle={SHIPPED_BUNDLE}", *(PLAIN if plain else []), *overrides])
    tr = build_tracker(cfg, est, seq.K, seq.rgb(0).shape[:2])
    if registration is not None:
        tr.registrar = tr.recovery.registrar = _Replay(est, registration)
    return tr


def _adds_user(T_user, seq, obj, i, G=None):
    """ADD-S (m) of a pose in the user's mesh frame against frame i's ground truth (or against pose G)."""
    pts = obj.model_points_user()
    G = seq.gt_pose(i) if G is None else G
    return adds(T_user[:3, :3], T_user[:3, 3], G[:3, :3], G[:3, 3], pts)


def test_tracking_follows_the_smooth_part(estimator, box_seq, box_object, first_registration):
    tr = _tracker(estimator, box_seq, first_registration)
    tr.register(box_seq.rgb(0), box_seq.mask(0))
    res = [tr.track(box_seq.rgb(i)) for i in range(1, 8)]
    errs = [_adds_user(r.T_cam_obj, box_seq, box_object, i) for i, r in enumerate(res, 1)]
    assert max(errs) < 0.1 * box_object.diameter, errs
    assert any(r.area_depth for r in res)  # the whole mask's area is fused as a depth


@pytest.mark.slow
def test_trained_tracks_better_than_untrained(estimator, untrained_estimator, box_seq, box_object,
                                             first_registration):
    mean = {}
    for name, est, reg in (("trained", estimator, first_registration), ("untrained", untrained_estimator, None)):
        tr = _tracker(est, box_seq, reg, "track.recovery=false")
        tr.register(box_seq.rgb(0), box_seq.mask(0))
        mean[name] = np.mean([_adds_user(tr.track(box_seq.rgb(i)).T_cam_obj, box_seq, box_object, i)
                              for i in range(1, 8)])
    assert mean["trained"] < 0.5 * mean["untrained"], mean


def test_lost_on_blank_frames_and_back(estimator, box_seq, box_object, first_registration):
    tr = _tracker(estimator, box_seq, first_registration)
    tr.register(box_seq.rgb(0), box_seq.mask(0))
    for i in range(1, 5):
        assert tr.track(box_seq.rgb(i)).state == TrackState.TRACKING
    blank = np.zeros_like(box_seq.rgb(0))
    for _ in range(3):
        res = tr.track(blank)
        assert res.state == TrackState.LOST and res.predicted
    states = [tr.track(box_seq.rgb(i)).state for i in range(5, 9)]
    assert TrackState.TRACKING in states[:2], states
    res = tr.track(box_seq.rgb(9))
    assert res.state == TrackState.TRACKING
    # Re-registered from ~20 hypotheses: within a quarter of the diameter (about 3 cm for the box).
    assert _adds_user(res.T_cam_obj, box_seq, box_object, 9) < 0.25 * box_object.diameter


def test_objects_share_networks_in_one_batch(estimator, box_seq, first_registration):
    a, b, solo = (_tracker(estimator, box_seq, first_registration, "track.recovery=false") for _ in range(3))
    for tr in (a, b, solo):
        tr.register(box_seq.rgb(0), box_seq.mask(0))
    both = MultiTracker([a, b]).step(box_seq.rgb(1))
    alone = solo.track(box_seq.rgb(1))
    for r in both:
        np.testing.assert_allclose(r.T_cam_obj, alone.T_cam_obj, atol=1e-4)


def test_misuse_is_refused(estimator, box_seq):
    tr = _tracker(estimator, box_seq)
    with pytest.raises(RuntimeError, match="register"):
        tr.track(box_seq.rgb(1))
    with pytest.raises(RgbtrackError, match="image is 320x240"):
        tr.register(np.zeros((240, 320, 3), np.uint8), np.ones((240, 320), bool))
    with pytest.raises(ConfigError, match="track refiner must be one of"):
        TrackSettings.from_config(refiner="sometimes")
    with pytest.raises(ConfigError, match="track.bogus: unknown key"):
        TrackSettings.from_config(bogus=1)
    with pytest.raises(ValueError, match="on_demand needs the contour step"):
        _tracker(estimator, box_seq, None, "track.refiner=on_demand")


def test_the_mask_area_is_a_depth_only_where_it_can_be_the_whole_silhouette():
    """AreaDepthCue.distance: the distance at which the render would cover the mask (area ~ 1/d^2); nothing for
    a mask on the border, far from the render's area, or shrunk faster than a depth error can (an occluder
    entering); the allowance grows with the frames since the last trusted ratio."""
    cue = AreaDepthCue((480, 640), area_jump=0.06)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]

    def stats(area, box=(200.0, 150.0, 300.0, 250.0)):
        return mask_stats(None) if area == 0 else MaskStats(area, np.array([250.0, 200.0]), np.array(box))

    assert cue.distance(T, stats(1100), 1000.0, 1) == pytest.approx(0.5 * np.sqrt(1000 / 1100))
    assert cue.distance(T, stats(1000, box=(0.0, 150.0, 100.0, 250.0)), 1000.0, 2) is None  # on the border
    assert cue.distance(T, stats(600), 1000.0, 2) is None  # 40 % short of the render
    assert cue.distance(T, stats(950), 1000.0, 2) is None  # 14 % smaller than a frame ago: occlusion
    assert cue.distance(T, stats(1080), 1000.0, 2) is not None  # 2 %: a depth error's pace
    assert cue.distance(T, stats(900), 1000.0, 3 + 24) == pytest.approx(0.5 * np.sqrt(1000 / 900))  # 5x allowance
    cue.reset()
    assert cue.distance(T, stats(700), 1000.0, 28, max_gap=None) is not None  # recovery: any gap
    with pytest.raises(ValueError, match="area_jump"):
        AreaDepthCue((480, 640), area_jump=0.0)


def test_recovery_starts_around_the_prediction_at_the_masks_centre(estimator, box_data, box_seq, box_object,
                                                                   first_registration):
    """Recovery's hypotheses: the predicted rotation first, at the mask's centre and the given depth; from a
    prediction 30 % too far and 20 deg off, the best refined one is nearer the truth than the prediction."""
    i = 5
    G = gt_centred(box_seq, box_object, i)
    T_pred = G.copy()
    T_pred[:3, 3] *= 1.1
    T_pred[:3, :3] = Rotation.from_rotvec([0.0, np.deg2rad(20.0), 0.0]).as_matrix() @ G[:3, :3]
    mask = _gt_mask(box_data, i)  # ground truth stands in for the 2D tracker's mask here
    tr = _tracker(estimator, box_seq, first_registration)
    hyps = tr.recovery.hypotheses(0, T_pred, mask_stats(mask).centre, box_seq.K, z=0.4)
    assert len(hyps) == tr.settings.recovery_hypotheses
    assert np.allclose(hyps[0, :3, :3], T_pred[:3, :3]) and np.allclose(hyps[:, 2, 3], 0.4)
    T, _ = tr.recovery.recover(Observation(box_seq.rgb(i), box_seq.K, mask=mask), 0, T_pred)
    assert _adds_user(T, None, box_object, None, G=G) < 0.5 * _adds_user(T_pred, None, box_object, None, G=G)


class _Scripted(MaskTracker):
    """A 2D tracker that reports the masks it is given, at confidence 0.95, and records rejections."""

    def __init__(self, masks):
        self.masks, self.rejected, self.confidence = list(masks), [], 0.95

    def _init(self, rgb, mask):
        pass

    def _step(self, rgb, prior):
        return self.masks.pop(0)

    def reject(self, mask):
        self.rejected.append(mask)


def test_a_mask_no_recovery_can_fit_is_rejected_to_the_2d_tracker(estimator, box_data, box_seq,
                                                                  first_registration):
    """After the box is tracked, the 2D tracker confidently reports a small disc where there is nothing: every
    recovered pose fails the contour-energy test, and each track.reject_after failures in a row the 2D
    tracker is told the disc is not the object; a frame without a mask starts the count again."""
    disc = np.zeros(box_seq.rgb(0).shape[:2], bool)
    disc[20:30, 20:30] = True
    masks = [_gt_mask(box_data, i) for i in (1, 2)] + [disc] * 4 + [np.zeros_like(disc)] + [disc] * 3
    tr = _tracker(estimator, box_seq, first_registration, "contour.use=true", "track.recovery_hypotheses=4",
                  "track.recovery_iterations=1")
    tr.mask_tracker = _Scripted(masks)
    tr.register(box_seq.rgb(0), box_seq.mask(0))
    results = [tr.track(box_seq.rgb(i)) for i in range(1, 11)]
    states = [r.state for r in results]
    assert states[:2] == [TrackState.TRACKING] * 2 and states[6] == TrackState.LOST, states
    assert TrackState.TRACKING not in states[2:], states
    assert all("contour_energy" in r.check.reasons for r in results[2:6]), [r.check.reasons for r in results]
    assert tr.settings.reject_after == 3 and len(tr.mask_tracker.rejected) == 2  # after frames 5 and 10
    assert all(m is disc for m in tr.mask_tracker.rejected)


def _gt_mask(box_data, i):
    """Frame i's visible mask from the BOP copy (evaluation data: a stand-in for a perfect 2D tracker)."""
    ds = BopDataset(box_data, "test")
    return ds.read_frame(0, ds.im_ids(0)[i]).masks_visib[0]


@pytest.mark.parametrize("wrong_deg", [90.0, 0.0])
def test_the_rotation_check_takes_what_the_scorer_prefers(monkeypatch, estimator, box_data, box_seq, box_object,
                                                          box_symmetries, first_registration, wrong_deg):
    """The check's mechanism, with a scorer that knows the truth (the shipped one does not: results.md): a pose
    90 deg off about the camera axis is replaced by the refined alternative nearest the truth; a right pose is
    kept (no alternative beats it by the margin)."""
    i = 3
    G = gt_centred(box_seq, box_object, i)
    tr = _tracker(estimator, box_seq, first_registration)
    obs = Observation(box_seq.rgb(i), box_seq.K, mask=_gt_mask(box_data, i), source="frame 3")

    def oracle(obs, obj, T):  # higher for rotations nearer the truth: 1 per 10 deg
        return -np.array([rot_err_deg(t[:3, :3], G[:3, :3], box_symmetries) for t in T]) / 10.0

    monkeypatch.setattr(estimator, "score", oracle)
    T0 = G.copy()
    T0[:3, :3] = Rotation.from_rotvec([0.0, 0.0, np.deg2rad(wrong_deg)]).as_matrix() @ G[:3, :3]
    T, score, switched = tr.recovery.rotation_check(obs, 0, T0, lambda T: True)
    if wrong_deg:
        assert switched and rot_err_deg(T[:3, :3], G[:3, :3], box_symmetries) < 0.5 * wrong_deg
    else:
        assert not switched and np.array_equal(T, T0)


def test_bf16_networks_move_poses_by_well_under_the_tracking_error(estimator, box_seq, box_object,
                                                                  first_registration):
    """precision=bf16 (what auto picks on AVX-512 / AMX CPUs) against fp32 over the first tracked frames."""
    bf16 = PoseEstimator.from_bundle(SHIPPED_BUNDLE, [box_object], renderer=estimator.renderer, precision="bf16")
    assert bf16.refiner.precision == "bf16" and estimator.refiner.precision in ("fp32", "bf16")
    fp32 = PoseEstimator.from_bundle(SHIPPED_BUNDLE, [box_object], renderer=estimator.renderer, precision="fp32")
    poses = {}
    for name, est in (("fp32", fp32), ("bf16", bf16)):
        tr = _tracker(est, box_seq, first_registration, "track.recovery=false")
        tr.register(box_seq.rgb(0), box_seq.mask(0))
        poses[name] = [tr.track(box_seq.rgb(i)).T_cam_obj for i in range(1, 6)]
    err = np.mean([_adds_user(T, box_seq, box_object, i) for i, T in enumerate(poses["fp32"], 1)])
    moved = np.mean([_adds_user(a, None, box_object, None, G=b)
                     for a, b in zip(poses["bf16"], poses["fp32"], strict=True)])
    assert moved < 0.25 * err, (moved, err)
    with pytest.raises(ValueError, match="precision"):
        PoseEstimator.from_bundle(SHIPPED_BUNDLE, [box_object], renderer=estimator.renderer, precision="int8")


@pytest.mark.slow
def test_an_object_that_reappears_elsewhere_is_registered_from_the_detectors_mask(estimator, box_seq, box_object,
                                                                                  first_registration):
    """With the bundle's segmenter as the 2D tracker: after blank frames the box comes back where the filter
    does not expect it (ten frames of fast motion later); the detector finds it anywhere, and recovery starts
    from its mask alone (rotations over the whole grid at the mask's centre), not around the stale prediction."""
    tr = _tracker(estimator, box_seq, first_registration, "mask_tracker.kind=auto")
    mt = tr.mask_tracker
    tr.register(box_seq.rgb(0), box_seq.mask(0))
    for i in range(1, 5):
        assert tr.track(box_seq.rgb(i)).state == TrackState.TRACKING
    for _ in range(3):
        assert tr.track(np.zeros_like(box_seq.rgb(0))).state == TrackState.LOST
    res = tr.track(box_seq.rgb(15))
    assert mt.detected and res.state in (TrackState.TRACKING, TrackState.RECOVERING)
    for i in (16, 17):
        res = tr.track(box_seq.rgb(i))
    assert res.state == TrackState.TRACKING
    # 20 hypotheses spread over the whole grid, then tracked for two frames: within 0.3 d (3.4 cm for the box)
    assert _adds_user(res.T_cam_obj, box_seq, box_object, 17) < 0.3 * box_object.diameter


def test_the_refiner_runs_only_when_the_contour_step_falls_behind(estimator, box_seq, box_object,
                                                                 first_registration):
    """refiner=on_demand: on the smooth stretch the contour step alone keeps the pose within 0.1 d on most
    frames without the network; a filter state 30 deg and half a diameter off (a bad prediction) leaves the
    contour step behind, and the network step runs on that frame."""
    tr = _tracker(estimator, box_seq, first_registration, "contour.use=true", "track.refiner=on_demand")
    tr.register(box_seq.rgb(0), box_seq.mask(0))
    res = [tr.track(box_seq.rgb(i)) for i in range(1, 8)]
    errs = [_adds_user(r.T_cam_obj, box_seq, box_object, i) for i, r in enumerate(res, 1)]
    assert max(errs) < 0.1 * box_object.diameter, errs
    assert sum(r.refiner for r in res) <= 3, [r.refiner for r in res]
    assert all(r.energy is not None and r.energy > 0 for r in res)
    T_off = tr.kf.pose.copy()
    T_off[:3, :3] = Rotation.from_rotvec([0.0, np.deg2rad(30.0), 0.0]).as_matrix() @ T_off[:3, :3]
    T_off[0, 3] += 0.5 * box_object.diameter
    tr.kf.reset(T_off)
    assert tr.track(box_seq.rgb(8)).refiner


def test_the_contour_energy_tells_a_wrong_pose_from_a_right_one(estimator, box_data, box_seq, box_object,
                                                                first_registration):
    """The loss test on the contour energy: with the sequence's colours, the true pose's silhouette edge sits
    where the colours change (energy under thresholds.max_energy), a pose half a diameter off does not."""
    tr = _tracker(estimator, box_seq, first_registration, "contour.use=true")
    tr.register(box_seq.rgb(0), box_seq.mask(0))
    i = 2
    G = gt_centred(box_seq, box_object, i)
    wrong = G.copy()
    wrong[0, 3] += 0.5 * box_object.diameter
    e = {name: tr.contour.energy(box_seq.rgb(i), box_seq.K, tr.contour_model, T, 1.0, tr._histograms)
         for name, T in (("right", G), ("wrong", wrong))}
    assert e["right"] < tr.th.max_energy < e["wrong"], e
    ms = mask_stats(_gt_mask(box_data, i))  # ground truth stands in for the 2D tracker's mask here
    check, _ = tr._check(Observation(box_seq.rgb(i), box_seq.K), wrong, ms, e["wrong"])
    assert "contour_energy" in check.reasons and not check.ok
