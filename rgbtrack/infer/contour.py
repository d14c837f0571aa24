"""The contour step (``refine.contour``): region-based pose alignment that needs no training.

As SRT3D (Stoiber et al. 2022) does it, in numpy and OpenCV:

- A **sparse viewpoint model** per object (``rgbtrack.render.templates.ContourModel``): for each of a few
  hundred view directions, the silhouette's contour sampled at P points, each stored as an object-frame
  point and an object-frame normal (the image normal, pointing out of the silhouette, lifted into 3D).
  Built once from renders and cached on disk (registration's template bank is the same model, denser).
- **Colour histograms** of this sequence (``ColorHistograms``): foreground inside the projected silhouette
  (or a given mask), background in a band around it; blended frame after frame.
- **Correspondence lines**: along each projected contour point's normal, the colours' foreground
  posteriors give, by a smoothed step model, a distribution of where the silhouette's edge really is. Its
  mean and variance are a 1D measurement per line.
- **Gauss-Newton** on the SE(3) increment (rotation about the object centre, translation, in camera axes)
  from those measurements, with Tikhonov regularisation, coarse to fine in the lines' pixel scale.

The contour's size in the image pins the distance, which RGB render-and-compare gets least right.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np

from rgbtrack.config import Configurable
from rgbtrack.geometry.camera import project_points, projection_jacobian
from rgbtrack.geometry.masks import mask_box
from rgbtrack.geometry.se3 import apply_centred_increment, centred_jacobian
from rgbtrack.render.templates import ContourModel


class ColorHistograms:
    """Foreground and background colour histograms of one sequence, ``bins`` per RGB channel.

    ``posterior`` is the foreground probability of each colour; ``update`` blends new pixels in with ``rate``
    (1 = replace, as on the first frame)."""

    def __init__(self, bins: int = 16):
        self.bins = int(bins)
        self.fg = np.full(self.bins**3, 1.0 / self.bins**3)
        self.bg = self.fg.copy()
        self.empty = True

    def index(self, rgb: np.ndarray) -> np.ndarray:
        """(..., 3) uint8 -> (...) bin indices."""
        q = (rgb.astype(np.int32) * self.bins) >> 8
        return (q[..., 0] * self.bins + q[..., 1]) * self.bins + q[..., 2]

    def posterior(self, rgb: np.ndarray) -> np.ndarray:
        """(..., 3) uint8 -> (...) float P(foreground | colour), equal priors."""
        i = self.index(rgb)
        f, b = self.fg[i], self.bg[i]
        return (f + 1e-6) / (f + b + 2e-6)

    def update(self, fg_pixels: np.ndarray, bg_pixels: np.ndarray, rate: float) -> None:
        """Blend in the histograms of fg_pixels and bg_pixels (M, 3) uint8."""
        if len(fg_pixels) < 10 or len(bg_pixels) < 10:
            return
        rate = 1.0 if self.empty else float(rate)
        for name, px in (("fg", fg_pixels), ("bg", bg_pixels)):
            h = np.bincount(self.index(px), minlength=self.bins**3).astype(np.float64)
            setattr(self, name, (1 - rate) * getattr(self, name) + rate * h / h.sum())
        self.empty = False

    def copy(self) -> ColorHistograms:
        out = ColorHistograms(self.bins)
        out.fg, out.bg, out.empty = self.fg.copy(), self.bg.copy(), self.empty
        return out


@dataclass
class ContourResult:
    """T_cam_obj (4, 4) after the step; energy: mean negative log-likelihood per line sample at the final
    contour (lower: the silhouette's edge sits where the colours change); hessian (6, 6) of the last
    iteration (rotation, translation; the measurements' information); lines: lines used in the last one;
    histograms: the sequence's histograms with this frame's colours blended in."""

    T_cam_obj: np.ndarray
    energy: float
    hessian: np.ndarray
    lines: int
    histograms: ColorHistograms


def _project(model: ContourModel, T: np.ndarray, K: np.ndarray):
    """Contour of the view nearest T: camera points (P, 3), pixels (P, 2), unit image normals (P, 2), loops."""
    v = model.view(T)
    R, t = T[:3, :3], T[:3, 3]
    p = model.points[v] @ R.T + t
    n = np.einsum("pij,pj->pi", projection_jacobian(p, K), model.normals[v] @ R.T)  # the normals' image direction
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    uv = project_points(p, K)
    return p, uv, n, model.loop[v]


def _in_front(model: ContourModel, T: np.ndarray, min_z: float = 1e-3) -> bool:
    """Whether every contour point of pose T's view is in front of the camera."""
    return bool(((model.points[model.view(T)] @ T[:3, :3].T)[:, 2] + T[2, 3] > min_z).all())


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def histogram_regions(sil: np.ndarray, band: int, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """A silhouette or mask (h, w) uint8 0/1 -> the regions colour histograms read, (h, w) bool each: inside it
    and ``margin`` px from its edge (all of it when that leaves too little), and a band of ``band`` px
    beyond ``margin`` px outside it, so that a pose a few pixels off does not mix the two."""
    inside = cv2.erode(sil, _disk(margin)) > 0 if margin else sil > 0
    if inside.sum() < 20:
        inside = sil > 0
    near = cv2.dilate(sil, _disk(margin)) if margin else sil
    return inside, (cv2.dilate(sil, _disk(margin + band)) > 0) & (near == 0)


@dataclass(frozen=True)
class ContourSettings(Configurable):
    """The contour step's settings (``contour`` in conf/track.yaml, where the defaults and their meaning are).

    use: run it in the tracker; views, points: the viewpoint model's icosphere subdivisions and contour points
    a view; scales: one Gauss-Newton iteration per entry, its line step in pixels (coarse to fine);
    half_length: samples on each side of the contour along a line; alpha: the smoothed step's amplitude
    (SRT3D's 0.36: a sample's side is never certain); lambda_rot, lambda_trans: Tikhonov weights on the
    rotation (per rad^2) and translation (per m^2) increments, in the measurements' information units
    (1 / px^2); min_sigma: floor of a line's standard deviation, px; bins: the colour histograms' bins per
    channel; band: their background band, px; margin: px on either side of the pose's contour they do not
    read; rate: a frame's histograms against the sequence's; hist_every: without a mask they are re-read at
    the current pose every this many iterations (the start pose's contour is the least sure); backtrack:
    halvings of a step that raises the energy before the step is dropped.
    """

    CONF: ClassVar[tuple[str, str]] = ("track.yaml", "contour")

    use: bool
    views: int
    points: int
    scales: tuple[float, ...]
    half_length: int
    alpha: float
    lambda_rot: float
    lambda_trans: float
    min_sigma: float
    bins: int
    band: int
    margin: int
    rate: float
    hist_every: int
    backtrack: int

    def __post_init__(self):
        if not self.scales or min(self.scales) <= 0:
            raise ValueError(f"scales must be positive pixel steps, got {list(self.scales)}")
        if not 0.0 < self.alpha < 0.5:
            raise ValueError(f"alpha must be in (0, 0.5), got {self.alpha}")
        for key in ("half_length", "bins", "points", "hist_every"):
            if getattr(self, key) < 1:
                raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")


class ContourRefiner:
    """The contour step: ``refine`` runs one Gauss-Newton iteration per entry of ``settings.scales``."""

    def __init__(self, settings: ContourSettings | None = None):
        self.settings = settings or ContourSettings.from_config()

    def regions(self, hw: tuple[int, int], model: ContourModel, T: np.ndarray, K: np.ndarray,
                mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, tuple[slice, slice]] | None:
        """The foreground and background regions (h, w) bool of pose T's projected silhouette, or of ``mask``
        (H, W) bool when given, within the window ``(rows, cols)`` of an (H, W) image that holds them; None
        when the silhouette is off the image."""
        H, W = hw
        pad = self.settings.margin + self.settings.band + 2
        if mask is not None:
            x0, y0, x1, y1 = mask_box(mask) + [0, 0, 1, 1]  # end-exclusive
        else:
            _, uv, _, loops = _project(model, T, K)
            x0, y0 = np.floor(uv.min(0)).astype(int)
            x1, y1 = np.ceil(uv.max(0)).astype(int) + 1
        win = (slice(max(0, y0 - pad), min(H, y1 + pad)), slice(max(0, x0 - pad), min(W, x1 + pad)))
        if win[0].start >= win[0].stop or win[1].start >= win[1].stop:  # the silhouette is off the image
            return None
        if mask is not None:
            sil = mask[win].astype(np.uint8)
        else:
            sil = np.zeros((win[0].stop - win[0].start, win[1].stop - win[1].start), np.uint8)
            off = np.array([win[1].start, win[0].start])
            for i in np.unique(loops):
                cv2.fillPoly(sil, [np.round(uv[loops == i] - off).astype(np.int32)], 1)
        inside, around = histogram_regions(sil, self.settings.band, 1 if mask is not None else self.settings.margin)
        return inside, around, win

    def update_histograms(self, hist: ColorHistograms, rgb: np.ndarray, K: np.ndarray, model: ContourModel,
                          T: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Blend rgb (H, W, 3)'s colours into ``hist``: the foreground inside ``mask`` (H, W) bool when given
        (a 2D tracker's), else inside pose T's projected silhouette; the background around it."""
        if mask is not None and not mask.any():
            return
        regions = self.regions(rgb.shape[:2], model, T, K, mask)
        if regions is None:
            return
        inside, around, win = regions
        crop = rgb[win]
        hist.update(crop[inside], crop[around], self.settings.rate)

    def lines(self, rgb: np.ndarray, uv: np.ndarray, n: np.ndarray, scale: float, hist: ColorHistograms):
        """Each line's edge offset along its normal -> (mean (L,) px, variance (L,) px^2, valid (L,) bool,
        negative log-likelihood (L,) of the colours given the edge at the current contour, per sample)."""
        H, W = rgb.shape[:2]
        k = self.settings.half_length
        s = (np.arange(-k, k) + 0.5) * scale  # sample centres; the edge sits between two of them
        xy = uv[:, None, :] + s[None, :, None] * n[:, None, :]
        ij = np.round(xy).astype(int)
        valid = ((ij[..., 0] >= 0) & (ij[..., 0] < W) & (ij[..., 1] >= 0) & (ij[..., 1] < H)).all(1)
        ij = ij[valid]
        pf = hist.posterior(rgb[ij[..., 1], ij[..., 0]])  # (L, 2k)
        a = self.settings.alpha
        log_in = np.log((0.5 + a) * pf + (0.5 - a) * (1 - pf))
        log_out = np.log((0.5 - a) * pf + (0.5 + a) * (1 - pf))
        # the edge before sample j (j = 0..2k): the samples before it are the object's, the others not
        c_in = np.concatenate([np.zeros((len(pf), 1)), np.cumsum(log_in, 1)], 1)
        c_out = np.concatenate([np.zeros((len(pf), 1)), np.cumsum(log_out, 1)], 1)
        ll = c_in + (c_out[:, -1:] - c_out)
        p = np.exp(ll - ll.max(1, keepdims=True))
        p /= p.sum(1, keepdims=True)
        edges = (np.arange(2 * k + 1) - k) * scale
        mean = p @ edges
        var = np.maximum(p @ edges**2 - mean**2 + scale**2 / 12.0, self.settings.min_sigma**2)
        return mean, var, valid, -ll[:, k] / (2 * k)

    def energy(self, rgb: np.ndarray, K: np.ndarray, model: ContourModel, T: np.ndarray, scale: float,
               hist: ColorHistograms) -> float:
        """Mean negative log-likelihood per line sample of the colours, given the edge at pose T's contour
        (inf where no line lies in the image)."""
        if not _in_front(model, T):
            return float("inf")
        _, uv, n, _ = _project(model, T, K)
        _, _, valid, nll = self.lines(rgb, uv, n, scale, hist)
        return float(nll.mean()) if valid.any() else float("inf")

    def step(self, rgb: np.ndarray, K: np.ndarray, model: ContourModel, T: np.ndarray, scale: float,
             hist: ColorHistograms) -> tuple[np.ndarray, np.ndarray, int]:
        """One regularised Gauss-Newton iteration from pose T (4, 4) -> (pose, Hessian (6, 6), lines used)."""
        p, uv, n, _ = _project(model, T, K)
        mean, var, valid, nll = self.lines(rgb, uv, n, scale, hist)
        lines = int(valid.sum())
        if lines < 6:
            return T, np.zeros((6, 6)), lines
        e0 = float(nll.mean())  # the energy at T (``energy``)
        p, n = p[valid], n[valid]
        g = np.einsum("li,lij->lj", n, projection_jacobian(p, K))  # n^T du/dp: (L, 3)
        J = centred_jacobian(p - T[:3, 3], g)  # (L, 6)
        w = 1.0 / var
        H = (J * w[:, None]).T @ J
        reg = np.diag([self.settings.lambda_rot] * 3 + [self.settings.lambda_trans] * 3)
        xi = np.linalg.solve(H + reg, (J * (w * mean)[:, None]).sum(0))
        # kept only where it lowers the energy (halved up to `backtrack` times): lines that are wrong
        # together (a look-alike background) cannot run away with the pose
        for _ in range(self.settings.backtrack + 1):
            T_new = apply_centred_increment(T, xi)
            if self.energy(rgb, K, model, T_new, scale, hist) <= e0:
                return T_new, H, lines
            xi = xi / 2
        return T, H, lines

    def refine(self, rgb: np.ndarray, K: np.ndarray, model: ContourModel, T_cam_obj: np.ndarray,
               hist: ColorHistograms | None = None, mask: np.ndarray | None = None) -> ContourResult:
        """Align pose T_cam_obj (4, 4) with the colour edges of rgb (H, W, 3) uint8 under K (3, 3).

        hist: the sequence's histograms so far (None: this frame's alone); this frame's colours are blended
        into a copy (``ContourResult.histograms``), from ``mask`` (H, W) bool when given, else from the pose's
        silhouette, re-read every ``hist_every`` iterations.
        """
        T = np.array(T_cam_obj, np.float64)
        seq = hist.copy() if hist is not None else ColorHistograms(self.settings.bins)
        frame = seq
        H, lines = np.zeros((6, 6)), 0
        for it, scale in enumerate(self.settings.scales):
            if not _in_front(model, T):  # a pose behind the camera has no contour to align
                break
            if it == 0 or (mask is None and it % self.settings.hist_every == 0):
                frame = seq.copy()
                self.update_histograms(frame, rgb, K, model, T, mask)
            T, H, lines = self.step(rgb, K, model, T, scale, frame)
        return ContourResult(T_cam_obj=T, energy=self.energy(rgb, K, model, T, self.settings.scales[-1], frame),
                             hessian=H, lines=lines, histograms=frame)
