"""Procedural images: textures for floors and distractors, and backgrounds, all from a numpy Generator."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rgbtrack.data.io import IMAGE_SUFFIXES


def _random_color(rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 256, 3).astype(np.float32)


def procedural_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """(size, size, 3) uint8: one of stripes, checker, noise blobs or a gradient, in random colours."""
    kind = rng.integers(4)
    a, b = _random_color(rng), _random_color(rng)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    if kind == 0:  # stripes at a random angle
        ang = rng.uniform(0, np.pi)
        freq = rng.uniform(3, 20)
        w = (np.sin(2 * np.pi * freq * (np.cos(ang) * xx + np.sin(ang) * yy)) > 0).astype(np.float32)
    elif kind == 1:  # checker
        n = rng.integers(2, 12)
        w = ((np.floor(xx * n) + np.floor(yy * n)) % 2).astype(np.float32)
    elif kind == 2:  # smooth noise blobs
        coarse = rng.random((rng.integers(3, 12),) * 2).astype(np.float32)
        w = cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC).clip(0, 1)
    else:  # gradient
        w = (xx * rng.uniform(-1, 1) + yy * rng.uniform(-1, 1)) % 1.0
    img = a + (b - a) * w[..., None]
    img += rng.standard_normal((size, size, 1), dtype=np.float32) * np.float32(rng.uniform(0, 12))  # grain
    return img.clip(0, 255).astype(np.uint8)


def procedural_background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """(height, width, 3) uint8 cluttered background: a texture plus random shapes, slightly blurred.

    Drawn at half size and upscaled (the blur hides the difference; a quarter of the pixels to draw)."""
    w, h = max(1, width // 2), max(1, height // 2)
    img = cv2.resize(procedural_texture(rng, 256), (w, h), interpolation=cv2.INTER_LINEAR)
    for _ in range(rng.integers(3, 15)):
        color = tuple(int(c) for c in _random_color(rng))
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        if rng.random() < 0.5:
            cv2.circle(img, centre, int(rng.integers(3, max(4, w // 6))), color, -1)
        else:
            rw, rh = rng.integers(3, max(4, w // 4), 2)
            cv2.rectangle(img, centre, (centre[0] + int(rw), centre[1] + int(rh)), color, -1)
    img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.25, 1.0))
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_LINEAR)


def list_images(folder: str | Path) -> list[Path]:
    """Image files of a user's background folder, sorted; ValueError naming the folder if it has none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: background folder not found")
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ValueError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in the background folder")
    return files
