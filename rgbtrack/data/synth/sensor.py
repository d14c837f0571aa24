"""What a camera does to a rendered sequence frame: motion blur of the moving object, white balance, gamma
and sensor noise (training images get these at training time instead, ``rgbtrack.train.augment``)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Sensor:
    """One sequence's camera response.

    Attributes:
        exposure: fraction of the frame interval the shutter is open (motion blur length = speed x exposure).
        noise_std: std of the per-pixel Gaussian noise, in 8-bit grey levels.
        gains: (3,) white-balance gains per RGB channel.
        gamma: output = input ** gamma (on [0, 1]).
    """

    exposure: float
    noise_std: float
    gains: tuple[float, float, float]
    gamma: float


def sample_sensor(rng: np.random.Generator, exposure: tuple[float, float], noise_std: tuple[float, float],
                  white_balance: float, gamma: tuple[float, float]) -> Sensor:
    gains = rng.uniform(1 - white_balance, 1 + white_balance, 3)
    return Sensor(exposure=float(rng.uniform(*exposure)), noise_std=float(rng.uniform(*noise_std)),
                  gains=tuple(float(g) for g in gains / gains.max()), gamma=float(rng.uniform(*gamma)))


def motion_blur(rgb: np.ndarray, mask: np.ndarray, velocity_px: np.ndarray, exposure: float) -> np.ndarray:
    """Blur the object (``mask``) along its image velocity, as a shutter open for ``exposure`` of a frame.

    rgb: (H, W, 3) uint8; mask: (H, W) bool; velocity_px: (2,) (du, dv) pixels per frame -> (H, W, 3) uint8.
    The blurred object is blended over the sharp frame with its blurred silhouette as alpha.
    """
    length = float(np.hypot(*velocity_px)) * exposure
    if length < 1.0 or not mask.any():
        return rgb
    k = int(np.ceil(length)) | 1
    kernel = np.zeros((k, k), np.float32)
    c = k // 2
    d = np.asarray(velocity_px, float) / np.hypot(*velocity_px) * length / 2
    cv2.line(kernel, (int(round(c - d[0])), int(round(c - d[1]))), (int(round(c + d[0])), int(round(c + d[1]))), 1.0)
    kernel /= kernel.sum()
    alpha = cv2.filter2D(mask.astype(np.float32), -1, kernel)[..., None]
    obj = cv2.filter2D(rgb.astype(np.float32) * mask[..., None], -1, kernel)
    blurred = obj / np.maximum(alpha, 1e-6)  # the object's colours smeared, not darkened by the background
    out = rgb * (1 - alpha) + blurred * alpha
    return out.clip(0, 255).astype(np.uint8)


def apply_sensor(rgb: np.ndarray, sensor: Sensor, rng: np.random.Generator) -> np.ndarray:
    """White balance, gamma and noise: (H, W, 3) uint8 -> (H, W, 3) uint8."""
    x = rgb.astype(np.float32) / 255.0 * np.asarray(sensor.gains, np.float32)
    x = np.clip(x, 0, 1) ** sensor.gamma * 255.0
    if sensor.noise_std > 0:
        x += rng.normal(0, sensor.noise_std, x.shape).astype(np.float32)
    return x.clip(0, 255).astype(np.uint8)
