"""Augmentation of observed crops, batched torch ops driven by one explicit generator (reproducible, resumable).

The rendered crop gets only the colour jitter (``p_rendered_color``, its own draws): at inference it comes
from the same renderer, but a rendered crop that never varies can serve the network as a lookup key for
the pose instead of being compared with the observed one. What the training images lack is widened here,
where it is cheap: other backgrounds than gen_data's procedural ones (real photographs, MegaPose-style
background swap behind the object's visible mask), other cameras (white balance, gamma, defocus and motion
blur, Gaussian and signal-dependent noise, JPEG) and occluders.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import kornia
import numpy as np
import torch

from rgbtrack.data.photos import photo_crop, photo_library
from rgbtrack.data.synth.textures import procedural_texture


@dataclass(frozen=True)
class AugmentSpec:
    """Probabilities and ranges of each augmentation; colour factors and white-balance gains are drawn in
    [1 - x, 1 + x], (lo, hi) pairs uniformly (motion_kernel: odd sizes, jpeg_quality: 0-100).

    Background swap: with p_background the crop's pixels outside the object's visible mask become a photo
    crop (a share background_photo_frac of swaps; scikit-image's bundled photos plus background_dir's images)
    or a procedural texture, each from a bank of background_bank crops made once per process and crop size.
    Noise: Gaussian std up to noise_std, plus a signal-dependent (shot) term of std up to shot_noise * sqrt(I).

    The values live in the ``augment`` node of conf/train.yaml (``rgbtrack.config.build``)."""

    p_background: float
    background_photo_frac: float
    background_bank: int
    background_dir: str | None
    p_patches: float
    max_patches: int
    patch_frac: tuple[float, float]
    p_color: float
    brightness: float
    contrast: float
    saturation: float
    p_white_balance: float
    white_balance: float
    p_gamma: float
    gamma: tuple[float, float]
    p_blur: float
    blur_sigma: tuple[float, float]
    p_motion_blur: float
    motion_kernel: tuple[int, int]
    p_noise: float
    noise_std: float
    p_shot_noise: float
    shot_noise: float
    p_jpeg: float
    jpeg_quality: tuple[float, float]
    p_rendered_color: float  # the rendered crop's colour jitter (augment_rendered)

    def __post_init__(self):
        for k, v in vars(self).items():
            if k.startswith("p_") or k == "background_photo_frac":
                if not 0.0 <= v <= 1.0:
                    raise ValueError(f"{k} must be in [0, 1], got {v}")
        lo, hi = self.motion_kernel
        if lo < 3 or lo % 2 == 0 or hi % 2 == 0 or hi < lo:
            raise ValueError(f"motion_kernel must be odd sizes 3 <= lo <= hi, got {list(self.motion_kernel)}")
        if not 1.0 <= self.jpeg_quality[0] <= self.jpeg_quality[1] <= 100.0:
            raise ValueError(f"jpeg_quality must be 1 <= lo <= hi <= 100, got {list(self.jpeg_quality)}")
        if self.gamma[0] <= 0 or self.gamma[1] < self.gamma[0]:
            raise ValueError(f"gamma must be 0 < lo <= hi, got {list(self.gamma)}")
        if self.background_bank < 1:
            raise ValueError(f"background_bank must be >= 1, got {self.background_bank}")


def _uniform(n: int, lo: float, hi: float, g: torch.Generator) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=g)


@functools.lru_cache(maxsize=4)
def background_banks(height: int, width: int, n: int, folder: str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(photos, textures): two (n, 3, height, width) uint8 banks of backgrounds, made once per process.

    Photos are random crops of ``photo_library(folder)``, textures ``procedural_texture``s, both from a fixed
    numpy seed: the banks are constants, which crop an item gets is drawn from the training generator."""
    rng = np.random.default_rng(20240)
    photos = photo_library(folder)
    ph = np.stack([photo_crop(rng, photos, width, height) for _ in range(n)])
    side = max(height, width)
    tx = np.stack([procedural_texture(rng, side)[:height, :width] for _ in range(n)])
    return (torch.from_numpy(ph).permute(0, 3, 1, 2).contiguous(),
            torch.from_numpy(np.ascontiguousarray(tx)).permute(0, 3, 1, 2).contiguous())


def _swap_background(out: torch.Tensor, mask: torch.Tensor | None, spec: AugmentSpec,
                     g: torch.Generator) -> torch.Tensor:
    """out (N, 3, S, S), mask (N, S, S) bool or None: pixels outside the mask of the picked items replaced."""
    n, _, h, w = out.shape
    pick = torch.rand(n, generator=g) < spec.p_background
    use_photo = torch.rand(n, generator=g) < spec.background_photo_frac
    idx = torch.randint(spec.background_bank, (n,), generator=g)
    flip = torch.rand(n, 2, generator=g) < 0.5
    if mask is None or not pick.any():
        return out
    photos, textures = background_banks(h, w, spec.background_bank, spec.background_dir)
    sel = pick.nonzero()[:, 0]
    bg = torch.where(use_photo[sel].view(-1, 1, 1, 1), photos[idx[sel]], textures[idx[sel]]).float() / 255.0
    bg = torch.where(flip[sel, 0].view(-1, 1, 1, 1), bg.flip(3), bg)
    bg = torch.where(flip[sel, 1].view(-1, 1, 1, 1), bg.flip(2), bg)
    out[sel] = torch.where(mask[sel, None].bool(), out[sel], bg)
    return out


def _patches(out: torch.Tensor, spec: AugmentSpec, g: torch.Generator) -> torch.Tensor:
    """Up to max_patches flat-coloured rectangles (occluders) on the picked items of out (N, 3, S, S)."""
    n, _, h, w = out.shape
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
        if on.any():
            inside = (ys >= y0) & (ys < y0 + ph) & (xs >= x0) & (xs < x0 + pw) & on.view(n, 1, 1)
            out = torch.where(inside[:, None], colour, out)
    return out


def color_jitter(out: torch.Tensor, spec: AugmentSpec, g: torch.Generator) -> torch.Tensor:
    """Brightness and white balance (one gain per channel), contrast, saturation, then gamma, each on the
    items picked with spec's p_color, p_white_balance and p_gamma: out (N, 3, S, S) float in [0, 1], changed
    in place and returned. The number of draws from ``g`` does not depend on what is picked."""
    n = out.shape[0]
    pick = torch.rand(n, generator=g) < spec.p_color
    b = _uniform(n, 1 - spec.brightness, 1 + spec.brightness, g)
    c = _uniform(n, 1 - spec.contrast, 1 + spec.contrast, g)
    s = _uniform(n, 1 - spec.saturation, 1 + spec.saturation, g)
    wb = torch.rand(n, generator=g) < spec.p_white_balance
    gains = 1 - spec.white_balance + 2 * spec.white_balance * torch.rand(n, 3, generator=g)
    gam = torch.rand(n, generator=g) < spec.p_gamma
    gamma = _uniform(n, *spec.gamma, g)
    if (pick | wb).any():
        sel = (pick | wb).nonzero()[:, 0]
        x = out[sel]
        gain = torch.where(pick[sel, None], b[sel, None], 1.0) * torch.where(wb[sel, None], gains[sel], 1.0)
        x = x * gain.view(-1, 3, 1, 1)
        cs = torch.where(pick[sel], c[sel], 1.0).view(-1, 1, 1, 1)
        ss = torch.where(pick[sel], s[sel], 1.0).view(-1, 1, 1, 1)
        mean = x.mean((1, 2, 3), keepdim=True)
        x = (x - mean) * cs + mean
        grey = 0.299 * x[:, :1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:3]
        out[sel] = ((x - grey) * ss + grey).clamp(0.0, 1.0)
    if gam.any():
        out[gam] = out[gam].clamp(0.0, 1.0) ** gamma[gam].view(-1, 1, 1, 1)
    return out


def augment_rgb(rgb: torch.Tensor, spec: AugmentSpec, g: torch.Generator,
                mask: torch.Tensor | None = None) -> torch.Tensor:
    """Background swap, occluding patches, colour (jitter, white balance, gamma), defocus and motion blur,
    Gaussian and shot noise, JPEG: in that order, each on a random subset of the batch.

    rgb: (N, 3, S, S) float in [0, 1] (CPU); mask: (N, S, S) bool, the object's visible pixels (no background
    swap without it) -> (N, 3, S, S) in [0, 1]. Every random draw comes from ``g``, the same number of draws
    whatever is picked, so a step's draws depend only on the generator's state. An op that picks no item
    leaves the image as it is, bit for bit.
    """
    n = rgb.shape[0]
    out = _swap_background(rgb.clone(), mask, spec, g)
    out = _patches(out, spec, g)
    out = color_jitter(out, spec, g)


    # defocus (Gaussian) and motion blur
    blur = torch.rand(n, generator=g) < spec.p_blur
    sigma = _uniform(n, *spec.blur_sigma, g)
    if blur.any():
        sig = sigma[blur].view(-1, 1).expand(-1, 2).contiguous()
        out[blur] = kornia.filters.gaussian_blur2d(out[blur], (7, 7), sig)
    motion = torch.rand(n, generator=g) < spec.p_motion_blur
    k_lo, k_hi = spec.motion_kernel
    ksize = 2 * torch.randint(k_lo // 2, k_hi // 2 + 1, (n,), generator=g) + 1
    angle = 360.0 * torch.rand(n, generator=g)
    direction = 2.0 * torch.rand(n, generator=g) - 1.0
    for k in ksize[motion].unique().tolist():
        sel = motion & (ksize == k)
        out[sel] = kornia.filters.motion_blur(out[sel], int(k), angle[sel], direction[sel], border_type="reflect")

    # noise: Gaussian and signal-dependent (shot), one normal draw: std = sqrt(sigma_g^2 + k^2 * I)
    noise = torch.rand(n, generator=g) < spec.p_noise
    std = _uniform(n, 0.0, spec.noise_std, g)
    shot = torch.rand(n, generator=g) < spec.p_shot_noise
    k_shot = _uniform(n, 0.0, spec.shot_noise, g)
    # the normal draws of the noisy items only, from a generator seeded by one draw of g (whatever is picked)
    noise_seed = int(torch.randint(2**62, (1,), generator=g))
    if (noise | shot).any():
        sel = (noise | shot).nonzero()[:, 0]
        z = torch.randn((len(sel), *out.shape[1:]), generator=torch.Generator().manual_seed(noise_seed))
        var_g = torch.where(noise[sel], std[sel], 0.0).square().view(-1, 1, 1, 1)
        var_s = torch.where(shot[sel], k_shot[sel], 0.0).square().view(-1, 1, 1, 1)
        x = out[sel]
        out[sel] = x + z * (var_g + var_s * x.clamp(min=0.0)).sqrt()
    out = out.clamp(0.0, 1.0)

    jpeg = torch.rand(n, generator=g) < spec.p_jpeg
    quality = _uniform(n, *spec.jpeg_quality, g)
    for i in jpeg.nonzero()[:, 0].tolist():
        out[i] = jpeg_roundtrip(out[i], int(round(float(quality[i]))))
    return out


def augment_rendered(rgb: torch.Tensor, spec: AugmentSpec, g: torch.Generator) -> torch.Tensor:
    """The rendered crop's augmentation: ``color_jitter`` on the items picked with p_rendered_color.

    rgb: (N, 3, S, S) float in [0, 1] -> (N, 3, S, S); draws as ``augment_rgb``'s (none when
    p_rendered_color is 0, so that runs without it keep their draws)."""
    if spec.p_rendered_color == 0:
        return rgb
    pick = torch.rand(rgb.shape[0], generator=g) < spec.p_rendered_color
    return torch.where(pick.view(-1, 1, 1, 1), color_jitter(rgb.clone(), spec, g), rgb)


def jpeg_roundtrip(img: torch.Tensor, quality: int) -> torch.Tensor:
    """img (3, S, S) RGB float in [0, 1] through OpenCV's JPEG codec at ``quality`` (a real codec, and 8x
    faster here than kornia's differentiable one, which training does not need) -> (3, S, S) float."""
    bgr = (img.flip(0).permute(1, 2, 0) * 255.0).round().to(torch.uint8).numpy()
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("OpenCV could not JPEG-encode an augmented crop")
    return torch.from_numpy(cv2.imdecode(buf, cv2.IMREAD_COLOR)).permute(2, 0, 1).flip(0).float() / 255.0
