"""The tracker on a rendered sequence: following it, losing it on blank frames and recovering."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from rgbtrack.geometry.pose_error import adds
from rgbtrack.infer.estimator import Observation
from rgbtrack.infer.kalman import PoseKalman
from rgbtrack.infer.mask_tracker import make_mask_tracker
from rgbtrack.infer.register import Registrar, Registration
from rgbtrack.infer.state import TrackState
from rgbtrack.infer.tracker import Tracker, TrackSettings, track_all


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


def _adds_user(T_user, seq, obj, i):
    """ADD-S (m) of a pose in the user's mesh frame against frame i's ground truth."""
    pts = obj.model_points_user()
    G = seq.gt_pose(i)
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
