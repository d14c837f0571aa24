"""The tracker on a rendered sequence: following it, losing it on blank frames and recovering."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rgbtrack.cli import SHIPPED_BUNDLE
from rgbtrack.data.bop import BopDataset
from rgbtrack.geometry.pose_error import adds
from rgbtrack.infer.estimator import MaskStats, Observation, PoseEstimator, mask_stats
from rgbtrack.infer.kalman import PoseKalman
from rgbtrack.infer.mask_tracker import make_mask_tracker
from rgbtrack.infer.register import Registrar, Registration
from rgbtrack.infer.state import TrackState
from rgbtrack.infer.tracker import Tracker, TrackSettings, track_all
from tests.infer.conftest import gt_centred, rot_err_deg


class _Replay(Registrar):
    """A default registrar whose first-frame registration is one computed beforehand (registration has its own
    tests; each run of it here would cost seconds); its depth rounds (recovery) are the real ones."""

    def __init__(self, estimator, registration: Registration):
        super().__init__(estimator)
        self.registration = registration

    def __call__(self, obs, obj, method=None):
        return copy.deepcopy(self.registration)


@pytest.fixture(scope="module")
def first_registration(estimator, box_seq):
    """The trained estimator's default registration of frame 0 (what Tracker.register computes)."""
    return Registrar(estimator)(Observation(box_seq.rgb(0), box_seq.K, mask=box_seq.mask(0)), 0)


def _tracker(est, seq, registration=None, **settings):
    """A tracker of the box; ``registration``: frame 0's, computed beforehand (None: computed by register)."""
    s = TrackSettings(**settings)
    registrar = None if registration is None else _Replay(est, registration)
    return Tracker(est, 0, seq.K, seq.rgb(0).shape[:2], registrar=registrar,
                   mask_tracker=make_mask_tracker("color") if s.recovery else None, kalman=PoseKalman(), settings=s)


def _adds_user(T_user, seq, obj, i, G=None):
    """ADD-S (m) of a pose in the user's mesh frame against frame i's ground truth (or against pose G)."""
    pts = obj.model_points_user()
    G = seq.gt_pose(i) if G is None else G
    return adds(T_user[:3, :3], T_user[:3, 3], G[:3, :3], G[:3, 3], pts)


def test_tracking_follows_the_smooth_part(estimator, box_seq, box_object, first_registration):
    tr = _tracker(estimator, box_seq, first_registration)
    tr.register(box_seq.rgb(0), box_seq.mask(0))
    errs = [_adds_user(tr.track(box_seq.rgb(i)).T_cam_obj, box_seq, box_object, i) for i in range(1, 8)]
    assert max(errs) < 0.1 * box_object.diameter, errs


@pytest.mark.slow
def test_trained_tracks_better_than_untrained(estimator, untrained_estimator, box_seq, box_object,
                                             first_registration):
    mean = {}
    for name, est, reg in (("trained", estimator, first_registration), ("untrained", untrained_estimator, None)):
        tr = _tracker(est, box_seq, reg, recovery=False)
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
    a, b, solo = (_tracker(estimator, box_seq, first_registration, recovery=False) for _ in range(3))
    for tr in (a, b, solo):
        tr.register(box_seq.rgb(0), box_seq.mask(0))
    both = track_all([a, b], box_seq.rgb(1))
    alone = solo.track(box_seq.rgb(1))
    for r in both:
        np.testing.assert_allclose(r.T_cam_obj, alone.T_cam_obj, atol=1e-4)


def test_misuse_is_refused(estimator, box_seq):
    tr = _tracker(estimator, box_seq)
    with pytest.raises(RuntimeError, match="register"):
        tr.track(box_seq.rgb(1))
    with pytest.raises(ValueError, match="image is 320x240"):
        tr.register(np.zeros((240, 320, 3), np.uint8), np.ones((240, 320), bool))
    with pytest.raises(ValueError, match="track input"):
        TrackSettings(input="sonar")


def test_the_mask_area_is_a_depth_only_where_it_can_be_the_whole_silhouette(estimator, box_seq):
    """area_distance: the distance at which the render would cover the mask (area ~ 1/d^2); nothing for a mask
    on the border, far from the render's area, or shrunk faster than a depth error can (an occluder entering);
    the allowance grows with the frames since the last trusted ratio."""
    tr = _tracker(estimator, box_seq)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]

    def stats(area, box=(200.0, 150.0, 300.0, 250.0)):
        return mask_stats(None) if area == 0 else MaskStats(area, np.array([250.0, 200.0]), np.array(box))

    tr.frame = 1
    assert tr.area_distance(T, stats(1100), 1000.0) == pytest.approx(0.5 * np.sqrt(1000 / 1100))
    tr.frame = 2
    assert tr.area_distance(T, stats(1000, box=(0.0, 150.0, 100.0, 250.0)), 1000.0) is None  # on the border
    assert tr.area_distance(T, stats(600), 1000.0) is None  # 40 % short of the render
    assert tr.area_distance(T, stats(950), 1000.0) is None  # 14 % smaller than a frame ago: occlusion
    assert tr.area_distance(T, stats(1080), 1000.0) is not None  # 2 %: a depth error's pace
    tr.frame = 3 + 24  # 25 frames on: the allowance is 5 times one frame's
    assert tr.area_distance(T, stats(900), 1000.0) == pytest.approx(0.5 * np.sqrt(1000 / 900))
    with pytest.raises(ValueError, match="area_jump"):
        TrackSettings(area_jump=0.0)


def test_a_partial_occlusion_does_not_send_the_depth_away(estimator, box_seq, box_object, first_registration):
    """A grey bar over the right half of the object (and the image) for 6 frames: the 2D tracker loses the
    object, then finds its visible half. That shrunken mask is not the whole silhouette, so neither tracking
    nor recovery (here with its mask-area depth on) takes depth from it, and z stays within 5 %; with the
    area-change test off (area_jump=100), recovery reads the half mask as the object moving away."""
    z_err = {}
    for name, jump in (("gated", 0.06), ("ungated", 100.0)):
        tr = _tracker(estimator, box_seq, first_registration, area_jump=jump, recovery_depth="mask",
                      recovery_depth_rounds=2)
        tr.register(box_seq.rgb(0), box_seq.mask(0))
        assert any([tr.track(box_seq.rgb(i)).area_depth for i in range(1, 4)])  # fused while the mask is whole
        fused, z_err[name] = [], []
        x0, _, x1, _ = mask_stats(box_seq.mask(0)).box.astype(int)  # the object barely moves in 10 frames
        for i in range(4, 10):
            rgb = box_seq.rgb(i).copy()
            rgb[:, (x0 + x1) // 2 - 5:] = 128
            res = tr.track(rgb)
            fused.append(res.area_depth)
            z_err[name].append(abs(res.T_cam_obj[2, 3] - box_seq.gt_pose(i)[2, 3]) / box_seq.gt_pose(i)[2, 3])
        if name == "gated":
            assert not any(fused), fused
    assert max(z_err["gated"]) < 0.05 and max(z_err["ungated"]) > 0.2, z_err


def test_recovery_starts_at_the_depth_the_reappeared_mask_implies(estimator, box_data, box_seq, box_object,
                                                                  first_registration):
    """A prediction 30 % too far: recovery_depth=mask starts the hypotheses at the mask's area depth, where the
    paper's prediction depth starts them at the prediction's."""
    i = 5
    G = gt_centred(box_seq, box_object, i)
    T_pred = G.copy()
    T_pred[:3, 3] *= 1.3
    obs = Observation(box_seq.rgb(i), box_seq.K, source="frame 5")
    mask = _gt_mask(box_data, i)  # ground truth stands in for the 2D tracker's mask here
    z = {}
    for mode in ("mask", "prediction"):
        tr = _tracker(estimator, box_seq, first_registration, recovery_depth=mode, recovery_depth_rounds=0)
        tr.register(box_seq.rgb(0), box_seq.mask(0))
        tr.last_mask = mask
        T, _ = tr.recover(obs, T_pred, mask_stats(mask))
        z[mode] = abs(T[2, 3] - G[2, 3]) / G[2, 3]
    assert z["mask"] < 0.08 and z["mask"] < 0.5 * z["prediction"], z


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
    tr.register(box_seq.rgb(0), box_seq.mask(0))
    tr.last_mask = _gt_mask(box_data, i)
    obs = Observation(box_seq.rgb(i), box_seq.K, source="frame 3")

    def oracle(obs, obj, T):  # higher for rotations nearer the truth: 1 per 10 deg
        return -np.array([rot_err_deg(t[:3, :3], G[:3, :3], box_symmetries) for t in T]) / 10.0

    monkeypatch.setattr(estimator, "score", oracle)
    T0 = G.copy()
    T0[:3, :3] = Rotation.from_rotvec([0.0, 0.0, np.deg2rad(wrong_deg)]).as_matrix() @ G[:3, :3]
    T, score, switched = tr._rotation_check(obs, T0, mask_stats(tr.last_mask))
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
        tr = _tracker(est, box_seq, first_registration, recovery=False)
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
    s = TrackSettings()
    mt = make_mask_tracker("auto", segmenter=estimator.segmenter, object_name=box_object.name,
                           diameter=box_object.diameter)
    tr = Tracker(estimator, 0, box_seq.K, box_seq.rgb(0).shape[:2], registrar=_Replay(estimator, first_registration),
                 mask_tracker=mt, kalman=PoseKalman(), settings=s)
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
