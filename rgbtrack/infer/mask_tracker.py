"""2D mask trackers: the object's visible mask in each RGB frame, from the first frame's mask.

The pose tracker runs one beside itself and reads its masks to detect tracking loss (mask too small, mask
centre far from the projected pose, mask area far from the rendered area) and to trigger re-registration.
A mask derived from the pose tracker's own pose cannot detect drift, so every tracker here finds the object
in the image: the ``prior`` of ``step`` (the mask rendered at the predicted pose) only says where to look.

Kinds (``make_mask_tracker``):

- ``learned`` (the default where the bundle holds a segmenter): the bundle's own segmenter
  (``rgbtrack.models.segmenter``), trained on gen_data's frames and visible masks; it tracks from its own
  previous mask and detects the object anywhere when it has none (after a loss, or for ``mask=auto``).
- ``color`` (the default otherwise): colour histograms of the object and its surroundings; offline, no weights,
  about 2 ms a 640x480 frame on one core.
- ``sam2``: an adapter of the SAM2 video predictor (the optional ``sam2`` extra; real checkpoints are the
  user's). Its plumbing is tested with a small randomly initialised model built from sam2's own config.
(An XMem adapter was removed: XMem is not a pip package, so it could never be tested here.)
"""

from __future__ import annotations

import collections
import contextlib
import copy
import functools
import importlib
import importlib.util
import pickle
import tempfile
from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
from PIL import Image

from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.masks import mask_box, mask_iou

# 8-bit conversions from RGB and the number of values of each channel after it (OpenCV's 8-bit hue is 0..179).
_COLOR_SPACES = {
    "rgb": (None, (256, 256, 256)),
    "hsv": (cv2.COLOR_RGB2HSV, (180, 256, 256)),
    "lab": (cv2.COLOR_RGB2LAB, (256, 256, 256)),
    "ycrcb": (cv2.COLOR_RGB2YCrCb, (256, 256, 256)),
}
_FAR_STRIDE = 4  # pixel stride of the whole-frame background update
_DISTRACTOR_VIEWS = 4  # the learned tracker's whole-frame detections it remembers distractors from
# The normalisation SAM2 was trained with.
_IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
_IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)

Box = tuple[int, int, int, int]  # (x0, y0, x1, y1) pixels, end-exclusive


class MaskTrackerError(RgbtrackError):
    """A mask tracker that cannot be built: missing package or checkpoint (one-line message naming it)."""


def _check_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.dtype} {rgb.shape}")
    return rgb


def _check_mask(mask: np.ndarray, shape: tuple[int, int], name: str) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.shape != shape:
        raise ValueError(f"{name} must be (H, W) = {shape} like rgb, got {mask.shape}")
    return np.ascontiguousarray(mask, dtype=bool)


def _bbox(mask: np.ndarray) -> Box | None:
    """End-exclusive Box of a (H, W) bool or 0/1 uint8 mask (``mask_box`` + 1 at the ends); None when empty."""
    box = mask_box(mask)
    return None if box is None else (int(box[0]), int(box[1]), int(box[2]) + 1, int(box[3]) + 1)


def _union(boxes: list[Box]) -> Box:
    x0, y0, x1, y1 = zip(*boxes, strict=True)
    return min(x0), min(y0), max(x1), max(y1)


def _centroid(mask: np.ndarray) -> np.ndarray:
    """(x, y) mean pixel of a non-empty (H, W) bool or 0/1 uint8 mask."""
    m = cv2.moments(mask.view(np.uint8), binaryImage=True)
    return np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """(h, w) uint8 0/1 -> the same with the holes of every blob filled (letters, stripes, highlights)."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = np.zeros_like(mask)
    cv2.drawContours(out, contours, -1, 1, thickness=cv2.FILLED)
    return out


class _Regions(NamedTuple):
    """A bool image (H, W) and its connected components: ``labels`` (H, W) int, ``areas`` (m,) px (0: the
    background)."""

    mask: np.ndarray
    labels: np.ndarray
    areas: np.ndarray


def _regions(mask: np.ndarray) -> _Regions:
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
    return _Regions(mask, labels, stats[:, cv2.CC_STAT_AREA])


def _mostly_inside(labels: np.ndarray, n: int, areas: np.ndarray, region: _Regions) -> np.ndarray:
    """(n - 1,) bool: whether each component 1..n-1 of ``labels`` (H, W) is mostly inside ``region``: more than
    half of it is, or more than half of the region's components it touches are, where those hold at least a
    quarter of its area (a distractor's detection grows and shrinks from frame to frame)."""
    inside = region.mask
    shared = np.zeros((n, len(region.areas)), np.int64)
    np.add.at(shared, (labels[inside], region.labels[inside]), 1)
    overlap = shared[1:].sum(1)
    touched = (shared[1:, 1:] > 0) @ region.areas[1:]
    return (overlap > 0.5 * areas) | ((overlap > 0.5 * touched) & (touched >= 0.25 * areas))


def _normalised(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (3, H, W) float32 with the ImageNet mean and std."""
    scaled = (rgb / 255.0).astype(np.float32)  # sam2's loader's order of operations: the same bits as its input
    return ((scaled - _IMAGENET_MEAN) / _IMAGENET_STD).transpose(2, 0, 1)


class MaskTracker(ABC):
    """Tracks one object's visible 2D mask through a sequence of RGB frames.

    ``init`` takes the first frame and its mask; ``step`` takes each later frame and returns the object's
    mask found in it, empty when the object is not seen (fully occluded, out of the frame, lost).

    After each step, ``confidence`` is the tracker's belief that the mask is the object (0..1; None for a
    tracker that has none) and ``detected`` whether the mask was found anywhere in the image rather than
    followed from the last one (a reappearance: recovery then starts from it alone).
    """

    confidence: float | None = None
    detected: bool = False

    def init(self, rgb: np.ndarray, mask: np.ndarray) -> None:
        """Starts a sequence. rgb: (H, W, 3) uint8; mask: (H, W) bool, the object's visible pixels.

        Raises:
            ValueError: wrong shapes or dtype, or an empty mask.
        """
        rgb = _check_rgb(rgb)
        mask = _check_mask(mask, rgb.shape[:2], "mask")
        if not mask.any():
            raise ValueError("mask is empty: the first frame's mask must show the object")
        self._shape = rgb.shape[:2]
        self._init(rgb, mask)

    def step(self, rgb: np.ndarray, prior: np.ndarray | None = None) -> np.ndarray:
        """The object's mask in the next frame.

        Args:
            rgb: (H, W, 3) uint8, the size of the first frame.
            prior: optional (H, W) bool, e.g. the mask rendered at the pose tracker's predicted pose: where to
                look. The returned mask comes from the image and may disagree with it.
        Returns:
            (H, W) bool, empty when the object is not seen.
        Raises:
            RuntimeError: ``init`` was not called.
            ValueError: rgb or prior of the wrong shape.
        """
        if not hasattr(self, "_shape"):
            raise RuntimeError(f"{type(self).__name__}.step called before init")
        rgb = _check_rgb(rgb)
        if rgb.shape[:2] != self._shape:
            raise ValueError(f"rgb is {rgb.shape[:2]}, the first frame was {self._shape}")
        if prior is not None:
            prior = _check_mask(prior, self._shape, "prior")
        return self._step(rgb, prior)

    def reject(self, mask: np.ndarray) -> None:
        """The pose tracker could not fit the object to ``mask`` (H, W) bool, this tracker's last mask, in
        several frames: it is something else. A tracker that can tell objects apart stops following it; the
        colour and sam2 trackers cannot, and keep it."""
        del mask  # nothing to change

    @abstractmethod
    def _init(self, rgb: np.ndarray, mask: np.ndarray) -> None:
        """init with checked inputs: rgb (H, W, 3) uint8, mask (H, W) bool, not empty."""

    @abstractmethod
    def _step(self, rgb: np.ndarray, prior: np.ndarray | None) -> np.ndarray:
        """step with checked inputs: rgb (H, W, 3) uint8, prior (H, W) bool or None -> (H, W) bool."""


class ColorMaskTracker(MaskTracker):
    """Colour-histogram mask tracker: the object's colours against its surroundings' colours.

    Colour model: a foreground histogram (object pixels) and a background histogram give each colour bin
    P(object | colour) = (f + eps) / (f + b + 2 eps), f and b normalised; a colour seen in neither gets 0.5.
    The background histogram averages two: the ring around the object (the search window outside the mask)
    and the rest of the frame (while tracking, every 4th pixel outside the search window).

    Each frame, inside a search window only: pixels with P >= ``threshold`` are candidates, pixels with P >=
    ``seed_threshold`` seeds (hysteresis: colours never seen on the object cannot make a detection on their own,
    but a new face next to known ones joins it). The candidates are cleaned (opening, then a closing sized to
    the object) and split into connected components. A component needs ``min_seeds`` seeds and at most
    ``max_growth`` times the object's last confident area and box side (an object merged with an occluder of a
    new colour is too big; where every component with enough seeds is too big, the candidates are taken again at
    ``strict_threshold``, colours that are evidence for the object). A component found while the object was
    missing, or one not touching the last mask's box and its motion, is a re-found object: it needs
    ``reacquire_area`` of the confident area and colours like the object's (Bhattacharyya coefficient >=
    ``reacquire_similarity`` on the coarse ``similarity_bins``). The component with the most seeds, discounted
    by its distance from where the object is expected (the prior's centre, the last mask's moved by its motion),
    wins; accepted components near it join it (an object cut in two by an occluder edge) and holes are filled.

    Search window: the prior's box when one is given, joined with the last mask's box, that box moved by the
    last motion and a box of the last confident mask's size (a partly hidden object may come back whole),
    enlarged ``window_scale`` times plus ``window_margin`` px a side. While the object is missing the window
    grows each frame and is the whole image after ``search_all_after`` frames; a mask found after a loss
    keeps the whole-image search on until a confident one confirms it, so a distractor found meanwhile is
    dropped when the object comes back. Whole-image searches teach the background model what is in front of
    the object (an occluder) or around it.

    The models follow the object slowly, from confident masks only (area within ``confident_area`` of the
    last confident one): the foreground histogram blends in the mask's colours at rate ``fg_rate``, the
    background ones the ring and the rest of the frame at ``bg_rate``; the background learns faster, so that
    an occluder coming near the object is background before it touches it.

    The defaults were chosen with ``scripts/bench_mask_tracker.py`` on gen_data sequences (640x480, box and
    demo objects): hsv with (32, 16, 8) bins beat rgb, lab, ycrcb and other bin counts there.

    Args:
        color_space: "rgb", "hsv", "lab" or "ycrcb" (8-bit OpenCV conversions).
        bins: histogram bins per channel; 1 ignores a channel (e.g. (30, 32, 1) is a hue-saturation histogram).
        window_scale: search window = expected box enlarged this many times about its centre ...
        window_margin: ... plus this many px on each side.
        threshold: P(object | colour) of candidate pixels.
        strict_threshold: candidates' P where every component with enough seeds is too big: the object
            merged with a neighbour of colours seen in neither model (P = 0.5).
        seed_threshold: P(object | colour) of seed pixels.
        eps: added to both normalised histograms: how much evidence a bin needs before it counts.
        fg_rate, bg_rate: exponential blend rates of the foreground and background histograms.
        min_area: masks smaller than this (px) are returned empty.
        min_seeds: seed pixels a component needs.
        max_growth: a component's area and box sides at most this many times the last confident mask's.
        reacquire_area: area of a re-found component, at least this fraction of the last confident mask's.
        reacquire_similarity: Bhattacharyya coefficient of a re-found component's colours with the object's.
        similarity_bins: per-channel bins of that comparison (at most ``bins``; a few hundred pixels fill the
            fine histogram too sparsely to compare). (4, 4, 1) in "hsv": hue x saturation, shading-blind.
        search_all_after: missing frames after which the whole image is searched.
        confident_area: (lo, hi) ratio of a mask's area to the last confident one for it to update the models.
    """

    def __init__(
        self,
        color_space: str = "hsv",
        bins: tuple[int, int, int] = (32, 16, 8),
        window_scale: float = 2.0,
        window_margin: int = 24,
        threshold: float = 0.45,
        strict_threshold: float = 0.55,
        seed_threshold: float = 0.7,
        eps: float = 1e-4,
        fg_rate: float = 0.1,
        bg_rate: float = 0.2,
        min_area: int = 40,
        min_seeds: int = 10,
        max_growth: float = 2.5,
        reacquire_area: float = 0.25,
        reacquire_similarity: float = 0.65,
        similarity_bins: tuple[int, int, int] = (4, 4, 1),
        search_all_after: int = 3,
        confident_area: tuple[float, float] = (0.6, 1.6),
    ):
        if color_space not in _COLOR_SPACES:
            raise ValueError(f"color_space {color_space!r}: choose one of {sorted(_COLOR_SPACES)}")
        bins = tuple(int(b) for b in bins)
        if len(bins) != 3 or min(bins) < 1 or bins[0] * bins[1] * bins[2] > 65536:
            raise ValueError(f"bins must be 3 positive ints (one per channel), at most 65536 in all, got {bins}")
        coarse = tuple(int(c) for c in similarity_bins)
        if len(coarse) != 3 or not all(1 <= c <= b for c, b in zip(coarse, bins, strict=True)):
            raise ValueError(f"similarity_bins must be 3 ints in 1..bins {bins}, got {similarity_bins}")
        if not 0.0 < threshold <= strict_threshold <= seed_threshold < 1.0:
            raise ValueError("need 0 < threshold <= strict_threshold <= seed_threshold < 1, got "
                             f"{threshold}, {strict_threshold}, {seed_threshold}")
        self.color_space = color_space
        self.bins = bins
        self.window_scale = float(window_scale)
        self.window_margin = int(window_margin)
        self.threshold = float(threshold)
        self.strict_threshold = float(strict_threshold)
        self.seed_threshold = float(seed_threshold)
        self.eps = float(eps)
        self.fg_rate = float(fg_rate)
        self.bg_rate = float(bg_rate)
        self.min_area = int(min_area)
        self.min_seeds = int(min_seeds)
        self.max_growth = float(max_growth)
        self.reacquire_area = float(reacquire_area)
        self.reacquire_similarity = float(reacquire_similarity)
        self.similarity_bins = coarse
        self.search_all_after = int(search_all_after)
        self.confident_area = (float(confident_area[0]), float(confident_area[1]))

        self._code, levels = _COLOR_SPACES[color_space]
        self._n_bins = bins[0] * bins[1] * bins[2]
        # value -> its channel's share of the flat bin index
        strides = (bins[1] * bins[2], bins[2], 1)
        self._luts = [(np.minimum(np.arange(256), n - 1) * b // n * s).astype(np.uint16)
                      for n, b, s in zip(levels, bins, strides, strict=True)]
        fine = np.unravel_index(np.arange(self._n_bins), bins)
        self._coarse = np.ravel_multi_index([f * c // b for f, c, b in zip(fine, coarse, bins, strict=True)], coarse)
        self._n_coarse = coarse[0] * coarse[1] * coarse[2]

    # --- colour models -------------------------------------------------------------------------------------

    def _index(self, rgb: np.ndarray) -> np.ndarray:
        """(h, w, 3) uint8 RGB -> (h, w) uint16 flat histogram bin of each pixel."""
        img = rgb if self._code is None else cv2.cvtColor(rgb, self._code)
        # take() is numpy's fastest gather; cv2.calcBackProject is no option, it reads a 3D numpy histogram
        # as a 2D multi-channel one
        idx = self._luts[0].take(img[..., 0])
        idx += self._luts[1].take(img[..., 1])
        idx += self._luts[2].take(img[..., 2])
        return idx

    def _hist(self, idx: np.ndarray, mask: np.ndarray) -> np.ndarray | None:
        """Normalised histogram (n_bins,) of the bins idx (h, w) under mask (h, w) bool; None when empty."""
        h = np.bincount(idx[mask], minlength=self._n_bins).astype(np.float64)
        total = h.sum()
        return h / total if total > 0 else None

    def _blend(self, model: str, idx: np.ndarray, mask: np.ndarray, rate: float) -> None:
        h = self._hist(idx, mask)
        if h is not None:
            setattr(self, model, (1 - rate) * getattr(self, model) + rate * h)

    def _update_table(self) -> None:
        # P(object | colour) as 0..255: a window's probabilities are then one uint8 gather
        bg = 0.5 * (self._bg_near + self._bg_far)
        p = (self._fg + self.eps) / (self._fg + bg + 2 * self.eps)
        self._table = np.round(p * 255).astype(np.uint8)

    def _update_far(self, rgb: np.ndarray) -> None:
        # the frame outside the search window: backgrounds that come into view (the camera moves) are known
        # before the object comes near them, and the object's faces not seen yet are not in it
        s = _FAR_STRIDE
        far = self._index(np.ascontiguousarray(rgb[::s, ::s]))
        outside = np.ones(far.shape, bool)
        x0, y0, x1, y1 = self._expand(self._box, self.window_scale)
        outside[y0 // s : -(-y1 // s), x0 // s : -(-x1 // s)] = False
        self._blend("_bg_far", far, outside, self.bg_rate)

    def _similarity(self, idx: np.ndarray, labels: np.ndarray, which: np.ndarray) -> np.ndarray:
        """Bhattacharyya coefficients (n_which,) of the chosen components' colours with the object model.

        idx, labels: (h, w) bins and component labels; which: (n_labels,) bool, the components to compare.
        """
        n = self._n_coarse
        rank = np.cumsum(which) - 1
        sel = which[labels]
        k = int(which.sum())
        h = np.bincount(rank[labels[sel]] * n + self._coarse.take(idx[sel]), minlength=k * n).reshape(k, n)
        f = np.bincount(self._coarse, weights=self._fg, minlength=n)
        return np.sqrt(h / h.sum(1, keepdims=True) * f).sum(1)

    # --- search window -------------------------------------------------------------------------------------

    def _expand(self, box: Box, scale: float) -> Box:
        H, W = self._shape
        x0, y0, x1, y1 = box
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        hw = (x1 - x0) * scale / 2 + self.window_margin
        hh = (y1 - y0) * scale / 2 + self.window_margin
        return (max(0, int(cx - hw)), max(0, int(cy - hh)), min(W, int(np.ceil(cx + hw))),
                min(H, int(np.ceil(cy + hh))))

    def _motion_box(self) -> Box:
        """The last mask's box joined with that box moved by the last motion."""
        x0, y0, x1, y1 = self._box
        dx, dy = np.round(self._velocity).astype(int)
        return _union([self._box, (x0 + dx, y0 + dy, x1 + dx, y1 + dy)])

    def _window(self, prior_box: Box | None) -> Box:
        H, W = self._shape
        if self._missing >= self.search_all_after or self._unconfirmed:
            return 0, 0, W, H
        (cx, cy), (w, h) = self._centre, self._confident_wh
        boxes = [self._motion_box(), (int(cx - w / 2), int(cy - h / 2), int(cx + w / 2) + 1, int(cy + h / 2) + 1)]
        if prior_box is not None:
            boxes.append(prior_box)
        return self._expand(_union(boxes), self.window_scale * (1 + self._missing))

    # --- tracking ------------------------------------------------------------------------------------------

    def _init(self, rgb: np.ndarray, mask: np.ndarray) -> None:
        idx = self._index(rgb)
        self._fg = self._hist(idx, mask)
        self._box = _bbox(mask)
        x0, y0, x1, y1 = self._expand(self._box, self.window_scale)
        ring = np.zeros_like(mask)
        ring[y0:y1, x0:x1] = True
        ring &= ~mask
        zeros = np.zeros_like(self._fg)
        self._bg_near = self._hist(idx, ring) if ring.any() else zeros
        self._bg_far = self._hist(idx, ~mask) if not mask.all() else zeros
        self._update_table()
        self._confident_area = int(np.count_nonzero(mask))
        self._confident_wh = (self._box[2] - self._box[0], self._box[3] - self._box[1])
        self._centre = self._anchor = _centroid(mask)
        self._velocity = np.zeros(2)
        self._missing = 0  # frames in a row with nothing found
        self._since_confident = 0  # frames since the last confident mask
        self._unconfirmed = False  # a mask was found after a loss, no confident one yet

    def _components(self, idx: np.ndarray, prob: np.ndarray, offset: tuple[int, int], searching: bool,
                    threshold: float):
        """Connected candidate components of a window and which of them may be the object.

        idx, prob: (h, w) bins and uint8 P(object | colour) of the window; offset: its (x0, y0) in the image;
        threshold: P(object | colour) of candidate pixels.
        Returns labels (h, w) int32, centroids (n, 2) image px, seeds (n,), ok (n,) bool and too_big (n,)
        bool (enough seeds, rejected for its size only).
        """
        cand = (prob >= round(threshold * 255)).view(np.uint8)
        k = max(3, int(np.sqrt(self._confident_area) / 10) | 1)  # small objects keep their thin parts
        cand = cv2.morphologyEx(cand, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        cand = cv2.morphologyEx(cand, cv2.MORPH_CLOSE, np.ones((k, k), np.uint8))
        n, labels, stats, cents = cv2.connectedComponentsWithStats(cand, connectivity=8)
        seeds = np.bincount(labels[prob >= round(self.seed_threshold * 255)], minlength=n)
        seeds[0] = 0  # the background label
        left, top, w, h, areas = (stats[:, i] for i in range(5))
        left, top = left + offset[0], top + offset[1]
        longest = self.max_growth * max(self._confident_wh)
        ok = seeds >= self.min_seeds
        too_big = ok & ((areas > self.max_growth * self._confident_area) | (w > longest) | (h > longest))
        ok &= ~too_big
        refound = ok.copy()
        if not searching:
            bx0, by0, bx1, by1 = self._motion_box()
            refound &= (left >= bx1) | (top >= by1) | (left + w <= bx0) | (top + h <= by0)
        ok[refound] &= areas[refound] >= self.reacquire_area * self._confident_area
        refound &= ok
        if refound.any():
            ok[refound] = self._similarity(idx, labels, refound) >= self.reacquire_similarity
        return labels, cents + offset, seeds, ok, too_big

    def _step(self, rgb: np.ndarray, prior: np.ndarray | None) -> np.ndarray:
        prior_box = None if prior is None else _bbox(prior)
        x0, y0, x1, y1 = window = self._window(prior_box)
        idx = self._index(np.ascontiguousarray(rgb[y0:y1, x0:x1]))
        prob = self._table.take(idx)
        searching = bool(self._missing or self._unconfirmed)
        labels, cents, seeds, ok, too_big = self._components(idx, prob, (x0, y0), searching, self.threshold)
        if not ok.any() and too_big.any():
            # the object merged with a neighbour of colours seen in neither model (P = 0.5, e.g. a distractor
            # lit anew): only colours that are evidence for the object may make it
            labels, cents, seeds, ok, _ = self._components(idx, prob, (x0, y0), searching, self.strict_threshold)
        if window == (0, 0, *self._shape[::-1]):
            # what is not the object in a whole-image search is background, e.g. an occluder in front of it
            s = _FAR_STRIDE
            self._blend("_bg_far", idx[::s, ::s], ~ok[labels[::s, ::s]], self.bg_rate)
            self._update_table()
        if not ok.any():
            return self._lost()

        # expected near the prior or the last mask moved by its motion; while searching near the last
        # confident mask, with a spread growing with the time since
        expect = [self._anchor if searching else self._centre + self._velocity]
        if prior_box is not None:
            expect.append(_centroid(prior))
        size = np.sqrt(self._confident_area)
        d = np.min([np.linalg.norm(cents - e, axis=1) for e in expect], axis=0)
        d /= size * (1.5 + np.sqrt(self._since_confident))
        best = int(np.argmax(np.where(ok, seeds * np.exp(-0.5 * d * d), -1.0)))
        keep = ok & (np.linalg.norm(cents - cents[best], axis=1) < size)
        chosen = _fill_holes(keep[labels].view(np.uint8))
        area = int(np.count_nonzero(chosen))
        if area < self.min_area:
            return self._lost()

        mask = np.zeros(self._shape, bool)
        mask[y0:y1, x0:x1] = chosen.view(bool)
        centre = _centroid(chosen) + (x0, y0)
        bx0, by0, bx1, by1 = _bbox(chosen)
        self._velocity = np.zeros(2) if searching else centre - self._centre
        self._centre, self._box, self._missing = centre, (bx0 + x0, by0 + y0, bx1 + x0, by1 + y0), 0
        lo, hi = self.confident_area
        confident = lo <= area / self._confident_area <= hi
        self._unconfirmed = searching and not confident
        if not confident:
            self._since_confident += 1
            return mask
        self._anchor, self._since_confident = centre, 0
        self._confident_area = area
        self._confident_wh = (self._box[2] - self._box[0], self._box[3] - self._box[1])
        self._blend("_fg", idx, chosen.view(bool), self.fg_rate)
        self._blend("_bg_near", idx, cv2.dilate(chosen, np.ones((5, 5), np.uint8)) == 0, self.bg_rate)
        self._update_far(rgb)
        self._update_table()
        return mask

    def _lost(self) -> np.ndarray:
        self._missing += 1
        self._since_confident += 1
        self._velocity = np.zeros(2)
        return np.zeros(self._shape, bool)


class LearnedMaskTracker(MaskTracker):
    """The bundle's segmenter as the 2D tracker and detector.

    Each frame it segments the window around its own last mask with that mask as the prior (tracking,
    ``Segmenter.track``); when it has no mask (the object was not seen in the last frame) or tracking finds
    nothing, it segments the whole frame without a prior (detection: the object anywhere in the image), and
    takes what it finds for the object come back only at confidence >= ``sure`` (a fragment of an occluder
    in the object's colours is found at 0.55-0.75, the object itself at 0.85-0.97 on held-out sequences). It
    never sees the pose tracker's pose: the ``prior`` of ``step`` is ignored. The mask is the most confident
    connected component of probability >= the segmenter's threshold (its mean probability; not the largest),
    with the components near it holding at least ``keep_fraction`` of its area (an object cut in two by an
    occluder); ``confidence`` is its mean probability, and a mask below ``min_confidence`` or ``min_area`` is
    not kept as the next prior.

    A tracked mask can lock onto something else while the object is hidden (an occluder, a distractor), and
    its own prior then keeps it there. So the whole frame is also segmented with no prior every
    ``redetect_every`` frames, and on every frame whose tracked mask is less confident than ``sure``; a
    detection that disagrees with the tracked mask (IoU < 0.5) and is more confident replaces it, as a
    re-found object (``detected``).

    Distractors: what such a whole-frame segmentation finds apart from a mask tracked at confidence >= ``sure``
    is something else that looks like the object. The last few of these views are remembered, and a
    detection mostly inside them is not taken for the object (a second copy of the object, or a ball of its
    colours, while the object itself is hidden); nor does a tracked mask grow onto them.

    Rejected masks: a mask the pose tracker could not fit the object to (``reject``) is something the
    segmenter took for the object at a confidence the distractor memory does not catch (part of a cup of the
    object's colours while the object was hidden). It is dropped, the next frame detects in the whole frame,
    and detections mostly inside it are not taken for the object for ``reject_frames`` frames.

    Args:
        segmenter: the bundle's Segmenter; channel: the object's output channel (``Segmenter.channel``).
        min_area, min_confidence, keep_fraction, redetect_every, sure, reject_frames: see above.
    """

    def __init__(self, segmenter, channel: int = 0, min_area: int = 40, min_confidence: float = 0.5,
                 keep_fraction: float = 0.2, redetect_every: int = 5, sure: float = 0.8, reject_frames: int = 30):
        if not 0 <= channel < len(segmenter.names):
            raise MaskTrackerError(f"segmenter channel {channel}: it has {len(segmenter.names)}")
        self.segmenter, self.channel = segmenter, int(channel)
        self.min_area, self.min_confidence = int(min_area), float(min_confidence)
        self.keep_fraction = float(keep_fraction)
        self.redetect_every, self.sure = max(1, int(redetect_every)), float(sure)
        self.reject_frames = int(reject_frames)

    def _mask(self, prob: np.ndarray, exclude: _Regions | None = None,
              followed: bool = False) -> tuple[np.ndarray, float]:
        """(H, W) probabilities -> (mask (H, W) bool, confidence): the most confident component (mean
        probability) of at least ``min_area`` px, with the components of at least ``keep_fraction`` of its area
        within one of its box sizes of its box (the object cut by an occluder). The most confident, not the
        largest: a distractor of the object's colours is often larger. Components mostly inside ``exclude``
        are left out, except, when the mask is ``followed`` from its prior, the most confident;
        its pixels inside ``exclude`` are then left out where enough of it remains (the object touching a
        distractor merges with it into one component)."""
        on = (prob >= self.segmenter.threshold).view(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(on, connectivity=8)
        areas = stats[1:, cv2.CC_STAT_AREA]
        ok = big = areas >= self.min_area
        if exclude is not None and big.any():
            ok = big & ~_mostly_inside(labels, n, areas, exclude)
        candidates = big if followed else ok
        if not candidates.any():
            return np.zeros(prob.shape, bool), 0.0
        mean = np.bincount(labels.ravel(), prob.ravel(), n)[1:] / areas
        best = int(np.argmax(np.where(candidates, mean, -1.0)))
        x, y, w, h = stats[1:, :4].T
        near = ((x <= x[best] + 2 * w[best]) & (x + w >= x[best] - w[best])
                & (y <= y[best] + 2 * h[best]) & (y + h >= y[best] - h[best]))
        keep = near & ok & (areas >= self.keep_fraction * areas[best])
        keep[best] = True
        mask = np.concatenate([[False], keep])[labels]
        if followed and exclude is not None:
            trimmed = mask & ~exclude.mask
            if trimmed.sum() >= max(self.min_area, self.keep_fraction * mask.sum()):
                mask = trimmed
        return mask, float(prob[mask].mean())

    def detect(self, rgb: np.ndarray) -> tuple[np.ndarray, float]:
        """The object anywhere in rgb (H, W, 3) uint8, no prior -> (mask (H, W) bool, confidence)."""
        return self._mask(self.segmenter.probabilities(_check_rgb(rgb))[self.channel])

    def _init(self, rgb: np.ndarray, mask: np.ndarray) -> None:
        self._last = mask
        self._frame = 0
        self._views: collections.deque = collections.deque(maxlen=_DISTRACTOR_VIEWS)
        self._distractors = None
        self._rejected: list[tuple[int, np.ndarray]] = []  # (frame, mask) the pose tracker could not fit
        self.confidence, self.detected = 1.0, False

    def reject(self, mask: np.ndarray) -> None:
        if mask is not None and mask.any():
            self._rejected.append((self._frame, mask))
        self._last = None
        self._update_exclusion()

    def _update_exclusion(self) -> None:
        """The regions detections are not taken from: the distractor views and the unexpired rejected masks."""
        self._rejected = [(f, m) for f, m in self._rejected if self._frame - f < self.reject_frames]
        regions = [*self._views, *(m for _, m in self._rejected)]
        seen = np.logical_or.reduce(regions) if regions else None
        self._distractors = _regions(seen) if seen is not None and seen.any() else None  # labelled once

    def _step(self, rgb: np.ndarray, prior: np.ndarray | None) -> np.ndarray:
        self._frame += 1
        if self._rejected and self._frame - self._rejected[0][0] >= self.reject_frames:
            self._update_exclusion()
        mask, conf, detected = np.zeros(rgb.shape[:2], bool), 0.0, False
        if self._last is not None:
            mask, conf = self._mask(self.segmenter.track(rgb, self._last, self.channel), self._distractors,
                                    followed=True)
            if mask.any() and (conf < self.sure or self._frame % self.redetect_every == 0):
                prob = self.segmenter.probabilities(rgb)[self.channel]
                if conf >= self.sure:
                    self._remember_distractors(prob, mask)
                found, found_conf = self._mask(prob, self._distractors)
                if found.any() and found_conf > conf and mask_iou(found, mask) < 0.5:
                    mask, conf, detected = found, found_conf, True
        if not mask.any():
            mask, conf = self._mask(self.segmenter.probabilities(rgb)[self.channel], self._distractors)
            if conf < self.sure:  # found with no prior: only a sure detection is the object come back
                mask, conf = np.zeros_like(mask), 0.0
            detected = bool(mask.any())
        self.confidence, self.detected = conf, detected
        self._last = mask if mask.any() and conf >= self.min_confidence else None
        return mask

    def _remember_distractors(self, prob: np.ndarray, mask: np.ndarray) -> None:
        """What the segmenter finds in the whole frame (H, W) ``prob`` apart from the confidently tracked
        ``mask`` (H, W) (components that do not touch it) is something else of the object's look: detections
        mostly inside what the last ``_DISTRACTOR_VIEWS`` such views found are not taken for the object later
        (the segmenter sees a distractor in some frames only; older views are dropped, as distractors move)."""
        n, labels = cv2.connectedComponents((prob >= self.segmenter.threshold).view(np.uint8), connectivity=8)
        near = cv2.dilate(mask.view(np.uint8), np.ones((15, 15), np.uint8)).view(bool)
        touching = np.bincount(labels[near], minlength=n) > 0
        touching[0] = True  # the background
        self._views.append(~touching[labels])
        self._update_exclusion()


def _import(module: str, what: str, package: str, install: str):
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise MaskTrackerError(f"{what} adapter needs the `{package}` package ({install}); not installed ({e})") from e


def _checkpoint(path: str | Path, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise MaskTrackerError(f"{path}: {what} checkpoint not found")
    return path


class _LatestFrames:
    """The frames a streamed SAM2 state reads, by frame index: the first one and the newest only."""

    def __init__(self, first):
        self.frames = {0: first}
        self.count = 1

    def append(self, frame) -> None:
        if self.count > 1:
            del self.frames[self.count - 1]
        self.frames[self.count] = frame
        self.count += 1

    def __getitem__(self, i: int):
        return self.frames[i]

    def __len__(self) -> int:
        return self.count


@contextlib.contextmanager
def _own_hydra(config_module: str):
    """Hydra's global state set up for ``config_module``'s configs, and put back as it was on exit.

    sam2 composes its model configs from that global state, which a running Hydra app (``rgbtrack.track``)
    already holds with its own config path; Hydra refuses a second initialisation.
    """
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.initialize import get_gh_backup, restore_gh_from_backup
    from hydra.version import VersionBase

    backup, base = get_gh_backup(), copy.copy(VersionBase.instance())
    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module, version_base="1.2"):  # what sam2 initialises itself with
            yield
    finally:
        restore_gh_from_backup(backup)
        VersionBase.set_instance(base)


class Sam2MaskTracker(MaskTracker):
    """The SAM2 video predictor (``sam2.build_sam.build_sam2_video_predictor``), fed one frame at a time.

    sam2 has no streaming API (its issues #134 and #388): ``init_state`` reads a folder of JPEG frames. Frame
    0 goes through one to create the state; each frame's tensor is then prepared as sam2's own loader
    prepares it (a bicubic resize to the model's square input, the ImageNet normalisation), appended to the
    state, and ``propagate_in_video`` runs on that frame alone. Only the first and the newest frame are kept,
    and the memory bank is pruned to the frames the model can still attend to, so a long video does not grow
    the state. The prior is not used: SAM2 tracks from its own memory of the image.

    Install: ``pip install iopath && SAM2_BUILD_CUDA=0 pip install --no-build-isolation --no-deps sam2``
    (sam2's torchvision dependency is not used by the video predictor, and the PyPI torchvision needs CUDA
    torch; without sam2's CUDA extension its hole filling is off).

    Args:
        checkpoint: e.g. ``sam2.1_hiera_small.pt`` (a dict whose ``"model"`` is the state dict).
        model_cfg: its config name in the sam2 package, e.g. ``configs/sam2.1/sam2.1_hiera_s.yaml``.
        device: torch device.
        overrides: Hydra overrides of that config, e.g. ``["++model.image_size=512"]`` (faster on a CPU).
    Raises:
        MaskTrackerError: the checkpoint file or the ``sam2`` package is missing, the config is not sam2's,
            or the checkpoint is not a model of that config.
    """

    _INSTALL = "pip install iopath && SAM2_BUILD_CUDA=0 pip install --no-build-isolation --no-deps sam2"

    def __init__(self, checkpoint: str | Path, model_cfg: str, device: str = "cpu", overrides: Sequence[str] = ()):
        self.checkpoint = _checkpoint(checkpoint, "SAM2")
        if importlib.util.find_spec("sam2") is None:
            raise MaskTrackerError(f"SAM2 adapter needs the `sam2` package ({self._INSTALL}); not installed")
        import torch
        from hydra.errors import InstantiationException, MissingConfigException

        self._torch = torch
        with _own_hydra("sam2"):
            build_sam = _import("sam2.build_sam", "SAM2", "sam2", self._INSTALL)
            try:
                self._predictor = build_sam.build_sam2_video_predictor(
                    model_cfg, str(self.checkpoint), device=device, hydra_overrides_extra=list(overrides))
            except MissingConfigException as e:
                raise MaskTrackerError(f"{model_cfg}: not a config of the sam2 package, e.g. "
                                       "configs/sam2.1/sam2.1_hiera_s.yaml") from e
            except InstantiationException as e:  # e.g. a module sam2 imports is missing (iopath)
                root = e
                while root.__cause__ is not None:
                    root = root.__cause__
                raise MaskTrackerError(f"{model_cfg}: sam2 could not build its model ({type(root).__name__}: "
                                       f"{str(root).strip().splitlines()[0]})") from e
            except (RuntimeError, KeyError, EOFError, pickle.UnpicklingError) as e:
                raise MaskTrackerError(f"{self.checkpoint}: not a SAM2 checkpoint of {model_cfg} "
                                       f"({type(e).__name__})") from e
        video = importlib.import_module("sam2.sam2_video_predictor")
        # one bar per frame is noise: sam2's bars go, rgbtrack's own stay (wrapped once per process)
        if not isinstance(video.tqdm, functools.partial):
            video.tqdm = functools.partial(video.tqdm, disable=True)
        p = self._predictor
        if importlib.util.find_spec("sam2._C") is None:
            p.fill_hole_area = 0  # its hole filling is the CUDA extension, which a CPU build has not
        self._memory = max(p.num_maskmem * p.memory_temporal_stride_for_eval, p.max_obj_ptrs_in_encoder)

    def _frame(self, rgb: np.ndarray):
        """(H, W, 3) uint8 -> (3, S, S) float32, as sam2's ``load_video_frames`` prepares a frame."""
        s = self._predictor.image_size
        small = np.asarray(Image.fromarray(rgb).resize((s, s), Image.Resampling.BICUBIC))
        return self._torch.from_numpy(_normalised(small))

    def _init(self, rgb: np.ndarray, mask: np.ndarray) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            Image.fromarray(rgb).save(Path(tmp) / "00000.jpg")
            self._state = self._predictor.init_state(video_path=tmp, offload_video_to_cpu=True)
        # the frame itself, not its JPEG, and not the features init_state cached from the JPEG
        self._state["images"] = _LatestFrames(self._frame(rgb))
        self._state["cached_features"].clear()
        self._predictor.add_new_mask(self._state, frame_idx=0, obj_id=1, mask=mask)

    def _step(self, rgb: np.ndarray, prior: np.ndarray | None) -> np.ndarray:
        frames = self._state["images"]
        frames.append(self._frame(rgb))
        self._state["num_frames"] = len(frames)
        t = len(frames) - 1
        for _, _, masks in self._predictor.propagate_in_video(self._state, start_frame_idx=t,
                                                              max_frame_num_to_track=0):
            self._forget(t + 1 - self._memory)  # keeps what the next frame may attend to
            return (masks[0, 0] > 0).cpu().numpy()
        raise RuntimeError(f"SAM2 propagate_in_video returned no mask for frame {t}")

    def _forget(self, before: int) -> None:
        """Drops the memory of the frames before ``before``, which the model no longer attends to."""
        banks = [out["non_cond_frame_outputs"] for out in self._state["output_dict_per_obj"].values()]
        banks += self._state["frames_tracked_per_obj"].values()
        for bank in banks:
            for i in [i for i in bank if 0 < i < before]:
                del bank[i]


_KINDS = ("auto", "learned", "color", "sam2")


def make_mask_tracker(kind: str = "auto", device: str = "cpu", checkpoint: str | Path | None = None,
                      model_cfg: str | None = None, overrides: Sequence[str] = (), segmenter=None,
                      object_name: str = "", diameter: float | None = None, bundle: str = "the bundle",
                      learned: dict | None = None, **kwargs) -> MaskTracker:
    """A mask tracker of ``kind`` ("auto": "learned" when there is a segmenter trained on the object, else
    "color"; "learned", "color", "sam2").

    Args:
        segmenter: the bundle's Segmenter (``PoseEstimator.segmenter``) or None; object_name, diameter: the
            tracked object's name and size (m), which pick its channel (``Segmenter.channel``); bundle: its
            file, for errors.
        learned: LearnedMaskTracker's settings (min_area, min_confidence, keep_fraction).
        device: the adapters' torch device.
        checkpoint: the adapters' weights file.
        model_cfg, overrides: sam2's config name and Hydra overrides of it (``Sam2MaskTracker``).
        kwargs: the colour tracker's settings (``ColorMaskTracker``).
    Raises:
        ValueError: unknown kind.
        MaskTrackerError: an adapter's package, checkpoint or config is missing or wrong.
    """
    if kind not in _KINDS:
        raise ValueError(f"mask tracker kind {kind!r}: choose one of {', '.join(_KINDS)}")
    channel = None if segmenter is None else segmenter.channel(object_name, diameter)
    if kind == "auto":
        kind = "learned" if channel is not None else "color"
    if kind == "learned":
        if segmenter is None:
            raise MaskTrackerError(f"mask_tracker.kind=learned: {bundle} holds no segmenter (train one with python -m "
                                   "rgbtrack.train model=segmenter and export it with segmenter=RUNDIR)")
        if channel is None:
            raise MaskTrackerError(f"mask_tracker.kind=learned: the segmenter of {bundle} was trained on "
                                   f"{', '.join(segmenter.names)}, not on {object_name!r}")
        return LearnedMaskTracker(segmenter, channel, **(learned or {}))
    if kind == "color":
        return ColorMaskTracker(**kwargs)
    if checkpoint is None:
        raise MaskTrackerError(f"mask_tracker.kind={kind} needs mask_tracker.checkpoint=PATH (its weights)")
    if model_cfg is None:
        raise MaskTrackerError("mask_tracker.kind=sam2 needs mask_tracker.model_cfg=NAME, e.g. "
                               "configs/sam2.1/sam2.1_hiera_s.yaml for sam2.1_hiera_small.pt")
    return Sam2MaskTracker(checkpoint, model_cfg, device=device, overrides=overrides)
