import numpy as np
import pytest

from rgbtrack.infer.state import FrameCheck, LossThresholds, TrackState, TrackStateMachine, check_frame

TH = LossThresholds(min_mask_area=40, theta1_px=30.0, theta2=0.5, max_energy=0.4, min_confidence=0.5,
                    occluded_area=False)  # explicit: the paper's symmetric area test
CENTER = np.array([320.0, 240.0])


def _check(mask_area=500, center_offset=0.0, render_area=500.0, energy=None, th=TH) -> FrameCheck:
    return check_frame(mask_area, CENTER + [center_offset, 0.0], CENTER, render_area, th, energy=energy)


OK = _check()
BLANK = _check(mask_area=0, render_area=500.0)
JUMP = _check(center_offset=80.0)


def test_good_frame_passes_every_test():
    assert OK.visible and OK.ok and OK.reasons == ()
    assert OK.center_px == 0.0 and OK.area_gap == 0.0 and OK.energy is None


@pytest.mark.parametrize(
    "kwargs, reason",
    [
        (dict(mask_area=39, render_area=39.0), "mask_small"),
        (dict(center_offset=30.5), "center_jump"),
        (dict(mask_area=751), "area_gap"),  # |751 - 500| / 500 = 0.502
        (dict(mask_area=249), "area_gap"),  # |249 - 500| / 500 = 0.502
        (dict(energy=0.4001), "contour_energy"),
    ],
)
def test_each_threshold_triggers_alone(kwargs, reason):
    check = _check(**kwargs)
    assert check.reasons == (reason,)
    assert not check.ok
    assert check.visible == (reason != "mask_small")


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(mask_area=40, render_area=40.0),
        dict(center_offset=30.0),
        dict(center_offset=29.5),
        dict(mask_area=750),
        dict(mask_area=250),
        dict(energy=0.4),
    ],
)
def test_values_at_or_just_inside_thresholds_pass(kwargs):
    check = _check(**kwargs)
    assert check.ok and check.reasons == ()


def test_several_failures_are_all_reported_and_unknowns_are_skipped():
    check = _check(center_offset=50.0, mask_area=2000, energy=0.9)
    assert check.reasons == ("center_jump", "area_gap", "contour_energy")
    unknown = check_frame(500, None, CENTER, None, TH)
    assert unknown.ok and unknown.center_px is None and unknown.area_gap is None
    # A pose whose render covers nothing (off screen) fails the area test against a visible mask.
    assert check_frame(500, CENTER, None, 0.0, TH).reasons == ("area_gap",)


def test_occluded_area_excuses_only_a_smaller_mask_whose_contour_fits():
    th = LossThresholds(min_mask_area=40, theta1_px=30.0, theta2=0.5, max_energy=0.4, min_confidence=0.5,
                        occluded_area=True)
    assert _check(mask_area=100, energy=0.3, th=th).ok  # a fifth of the silhouette seen: partly occluded
    assert _check(mask_area=100, energy=0.3).reasons == ("area_gap",)  # the paper's test fails it
    assert _check(mask_area=100, energy=0.5, th=th).reasons == ("area_gap", "contour_energy")
    assert _check(mask_area=1000, energy=0.3, th=th).reasons == ("area_gap",)  # larger: never occlusion
    assert _check(mask_area=100, th=th).reasons == ("area_gap",)  # no contour energy: the gap counts
    assert check_frame(500, CENTER, CENTER, None, th, energy=0.3).ok  # no render: no area test


def test_invisible_object_fails_only_on_visibility():
    check = _check(mask_area=10, center_offset=200.0, render_area=5000.0, energy=1.0)
    assert check.reasons == ("mask_small",)
    assert not check.visible and not check.ok
    assert check.center_px == 200.0  # still reported for the log


def test_custom_thresholds_and_validation():
    th = LossThresholds(min_mask_area=5, theta1_px=10.0, theta2=0.1, max_energy=None, min_confidence=0.5,
                        occluded_area=False)
    assert _check(mask_area=5, render_area=5.0, th=th).ok
    assert _check(center_offset=11.0, th=th).reasons == ("center_jump",)
    assert _check(mask_area=560, th=th).reasons == ("area_gap",)
    assert _check(energy=5.0, th=th).ok  # max_energy None: the energy is not tested
    assert _check(energy=float("nan")).reasons == ("contour_energy",)  # a contour step that found nothing
    with pytest.raises(ValueError, match="theta1_px"):
        LossThresholds.from_config(theta1_px=-1.0)
    assert LossThresholds.from_config() == LossThresholds.from_config({})  # the YAML's values


def test_scripted_sequence_loss_and_recovery():
    sm = TrackStateMachine()
    assert sm.state is TrackState.LOST  # nothing registered yet
    assert sm.reset() is TrackState.TRACKING
    for _ in range(3):
        assert sm.after_track(OK) is TrackState.TRACKING
        assert sm.frames_since_lost == 0
    # Blanked frame: lost.
    assert sm.after_track(BLANK) is TrackState.LOST
    assert sm.frames_since_lost == 1
    # Stays lost while invisible.
    for k in range(2, 5):
        assert sm.when_lost(BLANK) is TrackState.LOST
        assert sm.frames_since_lost == k
    # Reappears: the tracker must try recovery; the first try fails the tests.
    assert sm.when_lost(JUMP) is TrackState.RECOVERING
    assert sm.after_recovery(JUMP) is TrackState.RECOVERING
    # Next frame: recovery passes.
    assert sm.when_lost(JUMP) is TrackState.RECOVERING
    assert sm.frames_since_lost == 6
    assert sm.after_recovery(OK) is TrackState.TRACKING
    assert sm.frames_since_lost == 0
    assert sm.after_track(OK) is TrackState.TRACKING

    states = [s for s, _ in sm.history]
    assert states == (
        [TrackState.TRACKING] * 4 + [TrackState.LOST] * 4 + [TrackState.RECOVERING] * 3 + [TrackState.TRACKING] * 2
    )
    assert sm.history[4] == (TrackState.LOST, ("mask_small",))
    assert sm.history[9] == (TrackState.RECOVERING, ("center_jump",))


def test_failed_track_goes_to_recovering_and_may_recover_in_the_same_frame():
    sm = TrackStateMachine()
    sm.reset()
    assert sm.after_track(JUMP) is TrackState.RECOVERING
    assert sm.frames_since_lost == 1
    assert sm.after_recovery(OK) is TrackState.TRACKING
    # An invisible recovered pose check sends the machine to LOST.
    sm.after_track(JUMP)
    assert sm.after_recovery(BLANK) is TrackState.LOST
    # A re-registration also resumes tracking.
    assert sm.reset() is TrackState.TRACKING and sm.frames_since_lost == 0


def test_illegal_calls_raise():
    sm = TrackStateMachine()
    with pytest.raises(ValueError, match="after_track"):
        sm.after_track(OK)  # before any registration
    with pytest.raises(ValueError, match="after_recovery"):
        sm.after_recovery(OK)  # no RECOVERING verdict this frame
    sm.reset()
    with pytest.raises(ValueError, match="when_lost"):
        sm.when_lost(OK)
    with pytest.raises(ValueError, match="after_recovery"):
        sm.after_recovery(OK)
    sm.after_track(BLANK)
    with pytest.raises(ValueError, match="after_track"):
        sm.after_track(OK)  # while LOST
    with pytest.raises(ValueError, match="after_recovery"):
        sm.after_recovery(OK)  # lost and invisible: nothing to recover
    sm.when_lost(JUMP)
    sm.after_recovery(JUMP)
    with pytest.raises(ValueError, match="after_recovery"):
        sm.after_recovery(OK)  # one recovery check per frame
    assert sm.state is TrackState.RECOVERING


def test_a_mask_the_2d_tracker_doubts_counts_as_no_mask():
    """The loss tests read the 2D tracker's confidence beside the mask's area."""
    sure = check_frame(500, CENTER, CENTER, 500.0, TH, confidence=0.9)
    assert sure.ok and sure.confidence == 0.9
    doubt = check_frame(500, CENTER, CENTER, 500.0, TH, confidence=TH.min_confidence - 0.01)
    assert not doubt.visible and doubt.reasons == ("low_confidence",)
    assert check_frame(500, CENTER, CENTER, 500.0, TH).ok  # a tracker without confidence: the area alone
