"""The object's own 2D segmenter: a small fully convolutional encoder-decoder (a U-Net) that gives logits of
each trained object's visible mask in an image.

Input (N, 3 + 2 C, H, W) at the network's resolution (``input_hw``), for C objects: RGB / 255, then per
object a prior mask (its mask in the previous frame, 0/1) and a flag plane (1 where a prior is given, 0 for
detection). Output (N, C, H / 2, W / 2) logits; inference upsamples them.

It runs two ways, on one set of weights:

- detection: the whole frame resized to ``input_hw``, no prior: the object anywhere in the image, or absent;
- tracking: a window around the previous mask (``track_window``: ``crop_scale`` times its box, the aspect
  of ``input_hw``) warped to ``input_hw``, with that mask as the prior. A small object then keeps its detail,
  and the window says where to look.

The prior enters at the input, so the network learns to correct it (training shifts, dilates, erodes,
drops and misplaces it: ``rgbtrack.train.segmentation``); it never sees a pose.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from rgbtrack.geometry.crop import crop_window
from rgbtrack.geometry.masks import mask_box
from rgbtrack.models.precision import autocast


def prior_channels(n_objects: int) -> int:
    """Input channels for ``n_objects``: RGB plus a prior and a flag plane each."""
    return 3 + 2 * n_objects


def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class _Down(nn.Module):
    """Stride-2 conv then a residual 3x3 pair: (N, cin, H, W) -> (N, cout, H / 2, W / 2)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.down = _conv(cin, cout, 2)
        self.body = nn.Sequential(_conv(cout, cout), nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        x = self.down(x)
        return F.relu(x + self.body(x))


class _Up(nn.Module):
    """Bilinear x2 of the coarse map, joined with the skip: (N, cin, h, w), (N, cskip, 2h, 2w) -> (N, cout, 2h, 2w)."""

    def __init__(self, cin: int, cskip: int, cout: int):
        super().__init__()
        self.fuse = nn.Sequential(_conv(cin + cskip, cout), _conv(cout, cout))

    def forward(self, x, skip):
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.fuse(torch.cat([x, skip], 1))


class SegNet(nn.Module):
    """U-Net of four stride-2 stages with a global-context branch at the coarsest one.

    Args:
        n_objects: output channels, one per trained object (the bundle's objects, in obj_id order).
        widths: channels of the 1/2, 1/4, 1/8, 1/16 and 1/32 stages.
    Shapes: forward (N, 3 + 2 n_objects, H, W) -> (N, n_objects, ceil(H / 2), ceil(W / 2)) logits.
    """

    def __init__(self, n_objects: int = 1, widths: tuple[int, ...] = (16, 32, 48, 64, 96)):
        super().__init__()
        if n_objects < 1 or len(widths) != 5:
            raise ValueError(f"SegNet needs n_objects >= 1 and 5 widths, got {n_objects}, {list(widths)}")
        w = [int(x) for x in widths]
        self.n_objects = n_objects
        self.stem = _conv(prior_channels(n_objects), w[0], 2)
        self.downs = nn.ModuleList(_Down(a, b) for a, b in zip(w[:-1], w[1:], strict=True))
        # what the whole image holds (is the object anywhere?), added to every coarse position
        self.context = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(w[-1], w[-1], 1), nn.ReLU(inplace=True))
        self.ups = nn.ModuleList(_Up(w[i + 1], w[i], w[i]) for i in reversed(range(4)))
        self.head = nn.Conv2d(w[0], n_objects, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = [self.stem(x)]
        for d in self.downs:
            skips.append(d(skips[-1]))
        y = skips[-1] + self.context(skips[-1])
        for up, skip in zip(self.ups, reversed(skips[:-1]), strict=True):
            y = up(y, skip)
        return self.head(y)


def network_input(rgb: torch.Tensor, priors: torch.Tensor | None, n_objects: int) -> torch.Tensor:
    """The network's input from a batch at its resolution.

    rgb: (N, 3, H, W) float in [0, 1]; priors: (N, C, H, W) float 0/1 with NaN planes for "no prior" (see
    ``PRIOR_NONE``), or None for detection of every object -> (N, 3 + 2 C, H, W).
    """
    n, _, h, w = rgb.shape
    if priors is None:
        planes = rgb.new_zeros(n, 2 * n_objects, h, w)
    else:
        given = ~torch.isnan(priors[:, :, :1, :1]).expand(-1, -1, h, w)
        planes = torch.stack([torch.where(given, priors, 0.0), given.to(rgb.dtype)], 2).flatten(1, 2)
    return torch.cat([rgb, planes], 1)


PRIOR_NONE = float("nan")  # a prior plane filled with this means "no prior for this object" (detection)
MIN_WINDOW_PX = 64.0  # the tracking window is at least this wide (frame pixels)


def track_window(box, out_hw: tuple[int, int], scale: float, min_width: float = MIN_WINDOW_PX) -> np.ndarray:
    """The tracking window around a mask's box: (4,) [x0, y0, x1, y1] continuous pixels, centred on the box,
    ``scale`` times its larger side (the height counted at out_hw's aspect), at least ``min_width`` wide.

    box: (4,) ``mask_box``'s inclusive [x0, y0, x1, y1]."""
    h, w = out_hw
    cx, cy = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0
    bw, bh = box[2] - box[0] + 1.0, box[3] - box[1] + 1.0
    width = max(scale * max(bw, bh * w / h), min_width)
    height = width * h / w
    return np.array([cx - width / 2, cy - height / 2, cx + width / 2, cy + height / 2])


def window_affine(window: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """(2, 3) affine from frame pixels to the pixels of an out_hw image of ``window`` (``crop_window``)."""
    return crop_window(np.asarray(window, np.float64), out_hw)[:2]


def warp_window(image: np.ndarray, A: np.ndarray, out_hw: tuple[int, int], nearest: bool = False) -> np.ndarray:
    """``image`` (H, W[, 3]) seen through the window of affine A (2, 3) at out_hw; outside the frame is 0."""
    return cv2.warpAffine(image, A, (out_hw[1], out_hw[0]), flags=cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


@torch.no_grad()
def segment(model: SegNet, rgb, priors, input_hw: tuple[int, int], device="cpu", precision: str = "fp32"):
    """Per-object probabilities of a frame, at the frame's resolution.

    rgb: (H, W, 3) uint8; priors: (C, H, W) bool with None for an object without a prior, a list of C such
    entries, or None (detection of every object) -> (C, H, W) float32 in [0, 1].
    """
    H, W = rgb.shape[:2]
    h, w = input_hw
    small = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    x = torch.from_numpy(small).permute(2, 0, 1)[None].float().div_(255.0)
    p = None
    if priors is not None:
        planes = [np.full((h, w), PRIOR_NONE, np.float32) if m is None else
                  cv2.resize(np.asarray(m, np.uint8), (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
                  for m in priors]
        p = torch.from_numpy(np.stack(planes))[None]
    x = network_input(x, p, model.n_objects).to(device).contiguous(memory_format=torch.channels_last)
    with autocast(precision, device):
        logits = model(x).float()[0].cpu().numpy()
    # cv2 upsamples each plane several times faster than torch's interpolate on a CPU
    up = np.stack([cv2.resize(plane, (W, H), interpolation=cv2.INTER_LINEAR) for plane in logits])
    return 1.0 / (1.0 + np.exp(-np.clip(up, -30.0, 30.0)))


class Segmenter:
    """A trained SegNet with what inference needs to use it (a bundle's "segmenter" entry).

    Args:
        model: the network (eval mode, on ``device``); inputs: the entry's inputs (input_hw, obj_ids, names,
        threshold); precision: a resolved precision (``rgbtrack.models.precision``).
    """

    def __init__(self, model: SegNet, inputs: dict, device: str = "cpu", precision: str = "fp32"):
        self.model, self.inputs, self.device, self.precision = model, dict(inputs), device, precision
        self.names = list(inputs.get("names") or [str(i) for i in inputs["obj_ids"]])
        self.threshold = float(inputs["threshold"])

    def channel(self, name: str, diameter: float | None = None, max_ratio: float = 1.25) -> int | None:
        """The output channel of an object: the one trained under ``name``, else the one whose diameter (m) is
        nearest ``diameter`` and within ``max_ratio`` of it (the same object under another file name); None
        when neither fits (the segmenter was not trained on this object)."""
        if name in self.names:
            return self.names.index(name)
        sizes = self.inputs.get("diameters")
        if diameter is None or not sizes:
            return None
        ratio = np.maximum(np.asarray(sizes) / diameter, diameter / np.asarray(sizes))
        best = int(np.argmin(ratio))
        return best if ratio[best] <= max_ratio else None

    def probabilities(self, rgb, priors=None):
        """``segment`` with this network on the whole frame: rgb (H, W, 3) uint8, priors (a list of C (H, W)
        bool or None, or None: detection) -> (C, H, W) float32."""
        return segment(self.model, rgb, priors, tuple(self.inputs["input_hw"]), self.device, self.precision)

    def track(self, rgb, prior, channel: int):
        """Object ``channel``'s probabilities in rgb (H, W, 3) uint8 from its previous mask ``prior`` (H, W)
        bool, not empty: segmented in the tracking window around the prior -> (H, W) float32, 0 outside it."""
        hw = tuple(self.inputs["input_hw"])
        A = window_affine(track_window(mask_box(prior), hw, float(self.inputs["crop_scale"])), hw)
        priors = [None] * len(self.names)
        priors[channel] = warp_window(prior.astype(np.uint8), A, hw, nearest=True) > 0
        prob = segment(self.model, warp_window(rgb, A, hw), priors, hw, self.device, self.precision)[channel]
        H, W = rgb.shape[:2]
        return cv2.warpAffine(prob, A, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
