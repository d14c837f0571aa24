"""The bundle's segmenter as the 2D tracker and detector, on a held-out gen_data sequence (seed 2; the shipped
bundle trained on seed 0): it follows the box where random weights do not, finds it again after the full
occlusion, detects it with no first mask, and reports nothing confident where it is not."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rgbtrack.cli import SHIPPED_BUNDLE, compose
from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.masks import mask_iou
from rgbtrack.infer.mask_tracker import LearnedMaskTracker, MaskTrackerError, make_mask_tracker
from rgbtrack.infer.pipeline import run
from rgbtrack.models.bundle import load_bundle, save_bundle


def _gt(box_data, i: int) -> np.ndarray:
    return cv2.imread(str(box_data / "test" / "000000" / "mask_visib" / f"{i:06d}_000000.png"), 0) > 0


def _tracker(est, box_object) -> LearnedMaskTracker:
    t = make_mask_tracker("auto", segmenter=est.segmenter, object_name=box_object.name,
                          diameter=box_object.diameter)
    assert isinstance(t, LearnedMaskTracker)
    return t


def _follow(tracker, box_seq, box_data, frame=None) -> tuple[list[float], list[int | None]]:
    """IoU on each frame where the box is visible; per reappearance (after 3 or more frames unseen), the frames
    until it is found again (IoU >= 0.5; None: never). frame(i): the image of frame i (default the sequence's)."""
    frame = frame or box_seq.rgb
    tracker.init(frame(0), box_seq.mask(0))
    ious, unseen, refind, since = [], 0, [], None
    for i in range(1, len(box_seq)):
        mask, gt = tracker.step(frame(i)), _gt(box_data, i)
        if gt.sum() < 40:
            unseen += 1
            continue
        ious.append(mask_iou(mask, gt))
        if unseen >= 3:
            refind.append(None)
            since = 0
        if since is not None:
            if ious[-1] >= 0.5:
                refind[-1], since = since, None
            else:
                since += 1
        unseen = 0
    return ious, refind


@pytest.mark.slow
def test_the_trained_segmenter_follows_the_box_and_untrained_weights_do_not(estimator, untrained_estimator,
                                                                            box_object, box_seq, box_data):
    ious, refind = _follow(_tracker(estimator, box_object), box_seq, box_data)
    assert np.mean(ious) > 0.75, ious
    # the full occlusion: found again within 2 frames of reappearing
    assert len(refind) == 1 and refind[0] is not None and refind[0] <= 2, refind
    untrained, _ = _follow(_tracker(untrained_estimator, box_object), box_seq, box_data)
    assert np.mean(untrained) < 0.3 and np.mean(ious) > np.mean(untrained) + 0.4


@pytest.mark.slow
def test_the_detector_finds_the_box_without_a_first_mask_and_nothing_in_a_blank_frame(estimator, box_object,
                                                                                       box_seq):
    """(It also reports things where the box is not: behind a full occlusion, in 7 of scikit-image's 17
    photographs and in uniform noise (543 px at confidence 0.57); docs/results.md#the-2d-tracker counts them.
    This asserts what it does get right.)"""
    tracker = _tracker(estimator, box_object)
    mask, conf = tracker.detect(box_seq.rgb(0))
    assert mask_iou(mask, box_seq.mask(0)) > 0.75 and conf > 0.5
    mask, conf = tracker.detect(np.full((480, 640, 3), 128, np.uint8))
    assert mask.sum() < 40 or conf < 0.5, (mask.sum(), conf)


def test_a_second_box_seen_while_the_box_is_followed_is_not_taken_for_it_behind_the_occlusion(
        estimator, box_object, box_seq, box_data):
    """A copy of the box pasted into the top-left corner of every frame, where the box never goes: the detector
    alone takes the copy for the box while the box is hidden; the tracker, which saw the copy beside the box
    it was following, reports nothing there, and finds the box again when it reappears."""
    m0 = box_seq.mask(0)
    (y0, x0), (y1, x1) = np.argwhere(m0).min(0), np.argwhere(m0).max(0) + 1
    crop, shape = box_seq.rgb(0)[y0:y1, x0:x1], m0[y0:y1, x0:x1]
    copy = np.zeros(m0.shape, bool)
    copy[10:10 + shape.shape[0], 10:10 + shape.shape[1]] = shape
    assert not any((_gt(box_data, i) & copy).any() for i in range(len(box_seq)))

    def frame(i):
        rgb = box_seq.rgb(i).copy()
        rgb[copy] = crop[shape]
        return rgb

    tracker = _tracker(estimator, box_object)
    hidden = [i for i in range(1, len(box_seq)) if _gt(box_data, i).sum() < 40]
    assert len(hidden) >= 3
    assert all((tracker.detect(frame(i))[0] & copy).sum() > 0.5 * copy.sum() for i in hidden)
    tracker.init(frame(0), m0)
    for i in range(1, len(box_seq)):
        mask = tracker.step(frame(i))
        if i in hidden:
            assert not (mask & copy).any(), i
    ious, refind = _follow(_tracker(estimator, box_object), box_seq, box_data, frame)
    assert np.mean(ious) > 0.75 and len(refind) == 1 and refind[0] is not None and refind[0] <= 2, (ious, refind)


def test_a_rejected_mask_is_not_followed_and_the_box_is_found_instead(estimator, box_object, box_seq, box_data):
    """Started on the pasted copy of the box (a mask the pose tracker could not fit, say), the tracker follows
    the copy; once told (``reject``) it detects in the whole frame, leaves the copy out while the rejection
    lasts, and finds the box; when it expires the copy can be taken again."""
    m0 = box_seq.mask(0)
    (y0, x0), (y1, x1) = np.argwhere(m0).min(0), np.argwhere(m0).max(0) + 1
    crop, shape = box_seq.rgb(0)[y0:y1, x0:x1], m0[y0:y1, x0:x1]
    copy = np.zeros(m0.shape, bool)
    copy[10:10 + shape.shape[0], 10:10 + shape.shape[1]] = shape

    def frame(i):
        rgb = box_seq.rgb(i).copy()
        rgb[copy] = crop[shape]
        return rgb

    def rejecting_the_copy():
        t = _tracker(estimator, box_object)
        t.reject_frames = 4
        t.init(frame(0), copy)
        mask = t.step(frame(1))
        assert mask_iou(mask, copy) > 0.5  # without the rejection it follows the copy
        t.reject(mask)
        return t

    tracker = rejecting_the_copy()
    for i in (2, 3, 4):
        mask = tracker.step(frame(i))
        assert not (mask & copy).any() and mask_iou(mask, _gt(box_data, i)) > 0.5, i
    hidden = [i for i in range(1, len(box_seq)) if _gt(box_data, i).sum() < 40]
    tracker = rejecting_the_copy()
    taken = [(tracker.step(frame(i)) & copy).any() for i in hidden[:5]]
    # frames 2-4 of the tracker: rejected; from its frame 5 the copy is the best there is
    assert taken[:3] == [False] * 3 and any(taken[3:]), taken


def _bundle_without_segmenter(tmp_path):
    entries = load_bundle(SHIPPED_BUNDLE)
    entries.pop("segmenter", None)
    return save_bundle(tmp_path / "no_segmenter.pt", entries)


def _error(overrides) -> str:
    with pytest.raises(RgbtrackError) as e:
        run(compose("track", overrides))
    assert "\n" not in str(e.value)
    return str(e.value)


@pytest.mark.slow
def test_mask_auto_and_kind_learned_need_a_segmenter_and_a_confident_detection(box_data, tmp_path):
    seq = box_data / "sequences" / "000000"
    bare = _bundle_without_segmenter(tmp_path)
    base = [f"seq={seq}", "units=m", "progress=false", f"out={tmp_path / 'o'}"]
    assert "holds no segmenter" in _error([*base, f"bundle={bare}", "mask=auto"])
    assert "holds no segmenter" in _error([*base, f"bundle={bare}", "mask_tracker.kind=learned"])
    # a first frame with nothing of the box in it: the detector finds nothing confident, and says which frame
    empty = tmp_path / "empty"
    for sub in ("rgb", "mesh"):
        (empty / sub).mkdir(parents=True)
    (empty / "cam_K.txt").write_text((seq / "cam_K.txt").read_text())
    for f in (seq / "mesh").iterdir():
        (empty / "mesh" / f.name).write_bytes(f.read_bytes())
    grey = np.full((480, 640, 3), 128, np.uint8)
    for i in range(2):
        cv2.imwrite(str(empty / "rgb" / f"{i:06d}.png"), grey)
    err = _error([f"seq={empty}", "units=m", "progress=false", f"out={tmp_path / 'o2'}",
                  f"bundle={SHIPPED_BUNDLE}", "mask=auto"])
    assert "frame 000000" in err and "mask=auto found no confident" in err


def test_kind_learned_without_a_segmenter_is_one_line():
    with pytest.raises(MaskTrackerError, match="holds no segmenter"):
        make_mask_tracker("learned", segmenter=None, bundle="b.pt")
