"""Augmentation of observed crops, batched torch ops driven by one explicit generator (reproducible, resumable).

The rendered crop is left alone: at inference it comes from the same renderer, only the camera image varies.
"""

from __future__ import annotations

from dataclasses import dataclass

import kornia
import torch


@dataclass(frozen=True)
class AugmentSpec:
    """Probabilities and ranges of each augmentation; colour factors are drawn in [1 - x, 1 + x].

    The values live in the ``augment`` node of conf/train.yaml (``rgbtrack.config.build``)."""

    p_color: float
    brightness: float
    contrast: float
    saturation: float
    p_blur: float
    blur_sigma: tuple[float, float]
    p_noise: float
    noise_std: float
    p_patches: float
    max_patches: int
    patch_frac: tuple[float, float]


def _uniform(n: int, lo: float, hi: float, g: torch.Generator) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=g)


def augment_rgb(rgb: torch.Tensor, spec: AugmentSpec, g: torch.Generator) -> torch.Tensor:
    """Colour jitter, blur, noise and random occluding patches.

    rgb: (N, 3, S, S) float in [0, 1] (CPU) -> (N, 3, S, S) in [0, 1]; every random draw comes from ``g``.
    """
    n, _, h, w = rgb.shape
    out = rgb.clone()
    pick = torch.rand(n, generator=g) < spec.p_color
    b = torch.where(pick, _uniform(n, 1 - spec.brightness, 1 + spec.brightness, g), 1.0).view(n, 1, 1, 1)
    c = torch.where(pick, _uniform(n, 1 - spec.contrast, 1 + spec.contrast, g), 1.0).view(n, 1, 1, 1)
    s = torch.where(pick, _uniform(n, 1 - spec.saturation, 1 + spec.saturation, g), 1.0).view(n, 1, 1, 1)
    out = out * b
    out = (out - out.mean((1, 2, 3), keepdim=True)) * c + out.mean((1, 2, 3), keepdim=True)
    grey = (0.299 * out[:, :1] + 0.587 * out[:, 1:2] + 0.114 * out[:, 2:3])
    out = (out - grey) * s + grey

    blur = torch.rand(n, generator=g) < spec.p_blur
    sigma = _uniform(n, *spec.blur_sigma, g)
    if blur.any():
        sig = sigma[blur].view(-1, 1).expand(-1, 2).contiguous()
        out[blur] = kornia.filters.gaussian_blur2d(out[blur], (7, 7), sig)

    noise = (torch.rand(n, generator=g) < spec.p_noise).view(n, 1, 1, 1)
    std = _uniform(n, 0.0, spec.noise_std, g).view(n, 1, 1, 1)
    out = out + noise * std * torch.randn(out.shape, generator=g)

    patch = torch.rand(n, generator=g) < spec.p_patches
    counts = torch.randint(1, spec.max_patches + 1, (n,), generator=g)
    ys = torch.arange(h).view(1, h, 1)
    xs = torch.arange(w).view(1, 1, w)
    for k in range(spec.max_patches):
        on = patch & (counts > k)
        ph = (_uniform(n, *spec.patch_frac, g) * h).long().view(n, 1, 1)
        pw = (_uniform(n, *spec.patch_frac, g) * w).long().view(n, 1, 1)
        y0 = (torch.rand(n, generator=g) * h).long().view(n, 1, 1) - ph // 2
        x0 = (torch.rand(n, generator=g) * w).long().view(n, 1, 1) - pw // 2
        colour = torch.rand(n, 3, 1, 1, generator=g)
        inside = (ys >= y0) & (ys < y0 + ph) & (xs >= x0) & (xs < x0 + pw) & on.view(n, 1, 1)
        out = torch.where(inside[:, None], colour, out)
    return out.clamp(0.0, 1.0)
