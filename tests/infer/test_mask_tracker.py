"""2D mask trackers: the colour tracker on a generated sequence, the adapters' errors, input checks.

The sequence is gen_data's ``scene=small`` box sequence (160x120, 44 frames: smooth, fast, a full occlusion,
leaving the frame). The tracker sees its frames and first-frame mask only; the BOP ground truth scores it.
"""

from __future__ import annotations

import re
import sys

import numpy as np
import pytest
from scipy import ndimage

from rgbtrack.data.bop import BopDataset
from rgbtrack.data.demo_layout import DemoSequence
from rgbtrack.geometry.masks import mask_iou
from rgbtrack.infer.mask_tracker import (
    ColorMaskTracker,
    MaskTrackerError,
    Sam2MaskTracker,
    make_mask_tracker,
)

SEEN_PX = 40  # a mask smaller than this means "not seen"
# Measured on this sequence (gen_data seed 0): mean IoU 0.82 over its 22 frames with >= 40 visible px; the bound
# leaves margin for renderer differences between machines.
MIN_MEAN_IOU = 0.65
REFIND_FRAMES = 3  # frames after the object comes back within which it must be found again


@pytest.fixture(scope="module")
def small_seq(sequence_data):
    """(frames, first mask, gt visible masks, gt amodal masks) of a scene=small box sequence."""
    out = sequence_data("small_box")
    seq = DemoSequence(out / "sequences" / "000000")
    bop = BopDataset(out, split="test")
    frames = [bop.read_frame(0, i) for i in range(len(seq))]
    return ([seq.rgb(i) for i in range(len(seq))], seq.mask(0), [f.masks_visib[0] for f in frames],
            [f.masks[0] for f in frames])


@pytest.fixture(scope="module")
def tracked(small_seq):
    """The colour tracker's masks over the whole sequence (no prior), with the ground truth."""
    rgbs, mask0, gts, _ = small_seq
    tracker = make_mask_tracker("color")
    tracker.init(rgbs[0], mask0)
    return [tracker.step(rgb) for rgb in rgbs[1:]], gts[1:]


def test_iou_on_visible_frames(tracked):
    masks, gts = tracked
    ious = [mask_iou(m, g) for m, g in zip(masks, gts, strict=True) if g.sum() >= SEEN_PX]
    assert len(ious) >= 15
    assert np.mean(ious) > MIN_MEAN_IOU, f"mean IoU {np.mean(ious):.3f} over {len(ious)} visible frames"


def test_empty_when_fully_occluded(tracked):
    masks, gts = tracked
    hidden = [int(m.sum()) for m, g in zip(masks, gts, strict=True) if not g.any()]
    assert len(hidden) >= 5, "the sequence should have a full occlusion"
    assert max(hidden) < SEEN_PX, f"mask areas on fully hidden frames: {hidden}"


def test_found_again_after_occlusion(tracked):
    masks, gts = tracked
    visible = np.array([g.sum() > 0 for g in gts])
    # first visible frame after each run of >= 5 hidden frames
    returns = [i for i in range(5, len(visible)) if visible[i] and not visible[i - 5 : i].any()]
    assert returns, "the sequence should have the object come back after a full occlusion"
    for r in returns:
        best = max(mask_iou(masks[i], gts[i]) for i in range(r, min(r + REFIND_FRAMES, len(masks))))
        assert best > 0.5, f"object back at frame {r + 1} not found within {REFIND_FRAMES} frames"


def test_shifted_prior_is_not_copied(small_seq):
    """A prior 60 px off the object (a drifted pose) is a place to look, not the answer."""
    rgbs, mask0, gts, amodal = small_seq
    tracker = ColorMaskTracker()
    tracker.init(rgbs[0], mask0)
    for i in range(1, 6):  # the smooth start: the object is whole in view
        dx = 60 if np.nonzero(amodal[i])[1].mean() < rgbs[i].shape[1] / 2 else -60
        prior = ndimage.shift(amodal[i], (0, dx), order=0, cval=False)
        mask = tracker.step(rgbs[i], prior)
        assert mask_iou(mask, gts[i]) > 0.5, f"frame {i}: IoU with the object {mask_iou(mask, gts[i]):.2f}"
        assert mask_iou(mask, prior) < 0.1, f"frame {i}: the mask follows the prior"


def test_lost_object_is_found_by_whole_image_search(small_seq):
    """Occluded frames (a blank image) make the tracker search the whole image, where the object is found."""
    rgbs, mask0, gts, _ = small_seq
    tracker = ColorMaskTracker(search_all_after=2)
    tracker.init(rgbs[0], mask0)
    blank = np.full_like(rgbs[0], 127)
    for _ in range(3):
        assert not tracker.step(blank).any()
    # a frame with the object somewhere else: the first frame, mirrored
    mask = tracker.step(rgbs[0][:, ::-1].copy())
    assert mask_iou(mask, mask0[:, ::-1]) > 0.5


def test_a_neighbour_of_unseen_colour_is_not_merged_in():
    """A distractor whose colour neither model has seen (P = 0.5) touching the object makes one component too
    big for the object; only the colours that are evidence for the object are then candidates."""
    rgb = np.full((240, 320, 3), 127, np.uint8)
    obj = np.zeros((240, 320), bool)
    obj[100:140, 100:140] = True
    rgb[obj] = (200, 30, 30)
    nxt = rgb.copy()
    nxt[60:180, 140:220] = (0, 200, 200)  # appears beside the object in the next frame
    for strict, expect_iou in ((0.55, 0.9), (0.45, None)):  # 0.45 = the plain threshold: no second try
        tracker = ColorMaskTracker(strict_threshold=strict)
        tracker.init(rgb, obj)
        mask = tracker.step(nxt)
        if expect_iou is None:
            assert not mask.any(), "without the strict threshold the merged component is refused"
        else:
            assert mask_iou(mask, obj) > expect_iou, f"IoU {mask_iou(mask, obj):.2f}"


def test_adapters_name_missing_package(tmp_path, monkeypatch):
    ckpt = tmp_path / "weights.pt"
    ckpt.write_bytes(b"not a checkpoint")
    monkeypatch.setitem(sys.modules, "sam2", None)  # import sam2 -> ImportError
    with pytest.raises(MaskTrackerError, match="`sam2` package.*not installed"):
        Sam2MaskTracker(ckpt, "configs/sam2.1/sam2.1_hiera_s.yaml")


def test_adapters_name_missing_checkpoint(tmp_path):
    missing = tmp_path / "nope" / "sam2.1_hiera_small.pt"
    with pytest.raises(MaskTrackerError, match=re.escape(f"{missing}: SAM2 checkpoint not found")):
        make_mask_tracker("sam2", checkpoint=missing, model_cfg="configs/sam2.1/sam2.1_hiera_s.yaml")


def test_make_mask_tracker_kinds():
    assert isinstance(make_mask_tracker("color"), ColorMaskTracker)
    assert make_mask_tracker("color", bins=(8, 8, 4)).bins == (8, 8, 4)
    with pytest.raises(ValueError, match="color, sam2"):
        make_mask_tracker("grabcut")
    with pytest.raises(MaskTrackerError, match="kind=sam2 needs mask_tracker.checkpoint=PATH"):
        make_mask_tracker("sam2")
    with pytest.raises(MaskTrackerError, match="kind=sam2 needs mask_tracker.model_cfg=NAME"):
        make_mask_tracker("sam2", checkpoint="sam2.1_hiera_small.pt")


def test_input_checks():
    rgb = np.zeros((48, 64, 3), np.uint8)
    mask = np.zeros((48, 64), bool)
    mask[10:20, 10:20] = True
    tracker = ColorMaskTracker()
    with pytest.raises(RuntimeError, match="before init"):
        tracker.step(rgb)
    with pytest.raises(ValueError, match=r"mask must be \(H, W\) = \(48, 64\)"):
        tracker.init(rgb, mask[:40])
    with pytest.raises(ValueError, match="mask is empty"):
        tracker.init(rgb, np.zeros_like(mask))
    with pytest.raises(ValueError, match="uint8"):
        tracker.init(rgb.astype(np.float32), mask)
    tracker.init(rgb, mask)
    with pytest.raises(ValueError, match="first frame was"):
        tracker.step(rgb[:40])
    with pytest.raises(ValueError, match="prior must be"):
        tracker.step(rgb, mask[:, :32])
    with pytest.raises(ValueError, match="color_space"):
        ColorMaskTracker(color_space="cmyk")
