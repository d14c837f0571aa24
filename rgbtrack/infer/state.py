"""Tracking-loss tests and the tracking state machine of RGBTrack (paper section 5).

Each frame the tracker compares its pose with the observed object mask (``check_frame``):
the mask must be large enough to say the object is visible, and when it is, the mask's centre must lie
within ``theta1_px`` of the pose's projected centre, the mask area must match the rendered area up to a
relative gap of ``theta2``, and the contour step's energy at the pose (how well its silhouette's edge
sits where the image's colours change) must stay under ``max_energy``. With ``occluded_area`` a mask
smaller than the rendered silhouette is read as partial occlusion while the energy passes: only a gap
the contour also disowns fails.

States and what the tracker does in each:

- TRACKING: the previous pose was good; refine it on the new frame (tracking step), check the result
  and hand the check to ``after_track``.
- LOST: the object is not visible (occluded, out of view); report the Kalman filter's prediction and
  only check visibility each frame (``when_lost``) until the object reappears.
- RECOVERING: the object is visible but the pose failed a test (or the object just reappeared); try a
  recovery (re-registration around the prediction), check the recovered pose and hand the check to
  ``after_recovery``. A recovered pose is accepted only if it passes the same tests; until then the
  tracker reports the filter's prediction.

The machine starts LOST (no pose yet); ``reset()`` after a successful registration puts it in TRACKING.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import ClassVar

import numpy as np

from rgbtrack.config import Configurable


class TrackState(str, Enum):
    TRACKING = "tracking"
    LOST = "lost"
    RECOVERING = "recovering"


@dataclass(frozen=True)
class LossThresholds(Configurable):
    """Tracking-loss thresholds; a value exactly at a threshold passes.

    Attributes:
        min_mask_area: pixels; a mask smaller than this means the object is not visible.
        theta1_px: pixels; largest distance between the mask's centre and the estimated pose's projected centre.
        theta2: largest relative area gap |A_mask - A_render| / max(A_render, 1).
        max_energy: largest contour energy (mean negative log-likelihood per line sample; tested where the
            contour step ran); None: not tested.
        min_confidence: the 2D tracker's confidence (``MaskTracker.confidence``, 0..1) below which its mask
            does not count as the object seen (only tested for trackers that report one).
        occluded_area: a mask smaller than the rendered area fails the area test only where the contour
            energy fails too (something in front hides part of an object whose edges still fit); false
            (the paper): any gap over theta2 fails. Without a contour energy the gap always counts.
    Values: the ``thresholds`` node of conf/track.yaml (``LossThresholds.from_config()``).
    """

    CONF: ClassVar[tuple[str, str]] = ("track.yaml", "thresholds")

    min_mask_area: int
    theta1_px: float
    theta2: float
    max_energy: float | None
    min_confidence: float
    occluded_area: bool

    def __post_init__(self):
        for name in ("min_mask_area", "theta1_px", "theta2", "max_energy", "min_confidence"):
            value = getattr(self, name)
            if value is None and name == "max_energy":
                continue
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {value}")


@dataclass(frozen=True)
class FrameCheck:
    """The loss tests of one pose on one frame.

    Attributes:
        mask_area: pixels in the observed mask.
        center_px: pixels between the mask's centre and the pose's projected centre, None when either is unknown.
        area_gap: |A_mask - A_render| / max(A_render, 1), None without a rendered area.
        energy: the contour energy at the pose, None where the contour step did not run.
        visible: mask_area >= min_mask_area, and the 2D tracker's confidence >= min_confidence where it has one.
        ok: visible and every available test passed.
        reasons: names of the failed tests, from "mask_small", "low_confidence", "center_jump", "area_gap",
            "contour_energy".
        confidence: the 2D tracker's confidence, None for a tracker without one.
    """

    mask_area: int
    center_px: float | None
    area_gap: float | None
    energy: float | None
    visible: bool
    ok: bool
    reasons: tuple[str, ...]
    confidence: float | None = None


def check_frame(
    mask_area: int,
    mask_center: np.ndarray | None,
    pred_center: np.ndarray | None,
    render_area: float | None,
    th: LossThresholds,
    confidence: float | None = None,
    energy: float | None = None,
) -> FrameCheck:
    """Run the loss tests on one frame.

    mask_area: pixels in the observed mask. mask_center: (2,) pixel centre of the mask, or None.
    pred_center: (2,) pixel projection of the pose's object centre, or None (e.g. behind the camera).
    render_area: pixels covered by the mesh rendered at the pose, or None. confidence: the 2D tracker's
    (0..1), or None. energy: the contour energy at the pose, or None.

    A mask the 2D tracker is not confident of counts as no mask ("low_confidence"). An invisible object
    fails only "mask_small" (or "low_confidence"): its centre and area are noise, so the other tests
    are not applied (their numbers are still reported).
    """
    mask_area = int(mask_area)
    center_px = None
    if mask_center is not None and pred_center is not None:
        center_px = float(np.linalg.norm(np.asarray(mask_center, float) - np.asarray(pred_center, float)))
    area_gap = None if render_area is None else abs(mask_area - float(render_area)) / max(float(render_area), 1.0)
    energy = None if energy is None else float(energy)

    confident = confidence is None or confidence >= th.min_confidence
    visible = mask_area >= th.min_mask_area and confident
    if mask_area < th.min_mask_area:
        reasons = ("mask_small",)
    elif not confident:
        reasons = ("low_confidence",)
    else:
        energy_tested = energy is not None and th.max_energy is not None
        energy_fails = energy_tested and not energy <= th.max_energy
        occluded = (th.occluded_area and energy_tested and not energy_fails
                    and render_area is not None and mask_area < float(render_area))
        failed = [
            ("center_jump", center_px is not None and center_px > th.theta1_px),
            ("area_gap", area_gap is not None and area_gap > th.theta2 and not occluded),
            ("contour_energy", energy_fails),
        ]
        reasons = tuple(name for name, fail in failed if fail)
    return FrameCheck(mask_area, center_px, area_gap, energy, visible, visible and not reasons, reasons,
                      None if confidence is None else float(confidence))


class TrackStateMachine:
    """TRACKING / LOST / RECOVERING transitions from frame checks; no images, only logic.

    Per frame the tracker calls exactly one of ``after_track`` (state TRACKING) or ``when_lost`` (state
    LOST or RECOVERING), then ``after_recovery`` if that returned RECOVERING and it tried a recovery.
    ``reset()`` follows any successful registration.

    Attributes:
        state: the current TrackState.
        history: one (state, reasons) per call, for the per-frame log.
        frames_since_lost: frames since the state last left TRACKING, counting the frame it left; 0 while
            tracking. Before the first registration it counts the frames without a pose.
    """

    def __init__(self):
        self.state = TrackState.LOST
        self.history: list[tuple[TrackState, tuple[str, ...]]] = []
        self.frames_since_lost = 0
        self._may_recover = False  # a recovery check is legal only right after a RECOVERING verdict

    def _set(self, state: TrackState, reasons: tuple[str, ...]) -> TrackState:
        self.state = state
        self.history.append((state, reasons))
        self._may_recover = state is TrackState.RECOVERING
        if state is TrackState.TRACKING:
            self.frames_since_lost = 0
        return state

    def reset(self) -> TrackState:
        """A registration succeeded: TRACKING."""
        return self._set(TrackState.TRACKING, ())

    def after_track(self, check: FrameCheck) -> TrackState:
        """Verdict on a tracking step: ok -> TRACKING, not visible -> LOST, a failed test -> RECOVERING."""
        if self.state is not TrackState.TRACKING:
            raise ValueError(f"after_track needs state TRACKING, state is {self.state.value}")
        if check.ok:
            return self._set(TrackState.TRACKING, check.reasons)
        self.frames_since_lost = 1
        return self._set(TrackState.RECOVERING if check.visible else TrackState.LOST, check.reasons)

    def when_lost(self, check: FrameCheck) -> TrackState:
        """A frame while LOST or RECOVERING, before any recovery: not visible -> LOST, visible -> RECOVERING.

        On RECOVERING the tracker must now try a recovery and pass its check to ``after_recovery``.
        """
        if self.state is TrackState.TRACKING:
            raise ValueError("when_lost needs state LOST or RECOVERING, state is tracking")
        self.frames_since_lost += 1
        return self._set(TrackState.RECOVERING if check.visible else TrackState.LOST, check.reasons)

    def after_recovery(self, check: FrameCheck) -> TrackState:
        """Verdict on a recovered pose: ok -> TRACKING, not visible -> LOST, a failed test -> stays RECOVERING."""
        if not self._may_recover:
            raise ValueError(
                f"after_recovery needs a RECOVERING verdict from after_track or when_lost this frame, state is "
                f"{self.state.value}"
            )
        if check.ok:
            return self._set(TrackState.TRACKING, check.reasons)
        state = self._set(TrackState.RECOVERING if check.visible else TrackState.LOST, check.reasons)
        self._may_recover = False  # one recovery check per frame
        return state
