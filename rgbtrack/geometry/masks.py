"""Masks and per-frame flags: the bounding box of a 2D mask and the runs of True in a 1D flag array (numpy)."""

from __future__ import annotations

import cv2
import numpy as np

from rgbtrack.geometry.se3 import check_shape


def mask_box(mask: np.ndarray) -> np.ndarray | None:
    """Bounding box of the non-zero pixels of a 2D mask; None when it has none.

    mask: (H, W) bool or numbers (non-zero = inside) -> (4,) int64 ``[x0, y0, x1, y1]``: the column and row
    indices of the first and last inside pixels, both ends INCLUSIVE (a one-pixel mask at (u, v) gives
    [u, v, u, v]; width = x1 - x0 + 1). Other conventions derive from it: an end-exclusive box (slicing) is
    [x0, y0, x1 + 1, y1 + 1]; bop_toolkit's ``[x, y, w, h]`` (``calc_2d_bbox``) is [x0, y0, x1 - x0, y1 - y0].
    """
    mask = check_shape(mask, ("H", "W"), "mask")
    m = mask if mask.dtype in (np.uint8, bool) else mask != 0
    x, y, w, h = cv2.boundingRect(np.ascontiguousarray(m).view(np.uint8))
    return None if w == 0 else np.array([x, y, x + w - 1, y + h - 1], np.int64)


def box_centre(box: np.ndarray) -> np.ndarray:
    """(2,) float64 (u, v) centre of a ``mask_box`` box (4,): where registration back-projects the object's
    centre."""
    return np.array([(box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0])


def true_runs(flags: np.ndarray, min_len: int = 1) -> list[tuple[int, int]]:
    """Runs of consecutive True in a 1D flag array, in order.

    flags: (N,) bool (or numbers, non-zero = True); min_len: shorter runs are left out
    -> [(start, end), ...] python ints, end exclusive (N for a run reaching the end), so run k covers
    flags[start:end] and has length end - start.
    """
    flags = check_shape(flags, ("N",), "flags").astype(bool)
    d = np.diff(np.concatenate([[0], flags.view(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True) if b - a >= min_len]


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks; 1.0 when both are empty."""
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 1.0
