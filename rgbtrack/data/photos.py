"""Real photographs for backgrounds and textures, numpy only (gen_data and training both use them).

The bundled set is the photographs that scikit-image ships inside its wheel (``skimage/data/*.png|jpg``):
they are read straight from that folder with Pillow, so nothing is ever downloaded (``skimage.data``'s
fetchers, which may reach for the network through pooch, are never called). A user's folder adds its images.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from rgbtrack.data.synth.textures import list_images

# Photographs (not drawings, masks or charts) in scikit-image's wheel; a missing one is skipped.
BUNDLED_PHOTOS = (
    "astronaut.png", "brick.png", "camera.png", "cell.png", "chelsea.png", "coffee.png", "coins.png", "grass.png",
    "gravel.png", "hubble_deep_field.jpg", "ihc.png", "moon.png", "motorcycle_left.png", "page.png", "retina.jpg",
    "rocket.jpg", "text.png",
)


def bundled_photo_dir() -> Path | None:
    """scikit-image's data folder (found without importing skimage), or None when it is not installed."""
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0]) / "data"


def _read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file (grey and RGBA converted); ValueError naming it if unreadable."""
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), np.uint8)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: cannot read image ({type(e).__name__})") from None


@functools.lru_cache(maxsize=1)
def _bundled() -> tuple[np.ndarray, ...]:
    root = bundled_photo_dir()
    if root is None:
        return ()
    out = []
    for name in BUNDLED_PHOTOS:
        if (root / name).is_file():
            try:
                img = _read_rgb(root / name)
            except ValueError:
                continue
            img.setflags(write=False)  # shared by every caller of the process
            out.append(img)
    return tuple(out)


def photo_library(folder: str | Path | None = None) -> list[np.ndarray]:
    """RGB uint8 (H, W, 3) photographs: scikit-image's bundled ones, then every image of ``folder`` when given.

    The bundled set is read once per process (read-only arrays). A missing or empty folder, an unreadable
    image in it, or no photograph at all: a one-line ValueError naming the path."""
    photos = list(_bundled())
    if folder is not None:
        photos += [_read_rgb(p) for p in list_images(folder)]
    if not photos:
        raise ValueError(f"{bundled_photo_dir() or 'skimage/data'}: no photographs (install scikit-image or give a "
                         "folder of images)")
    return photos


def photo_crop(rng: np.random.Generator, photos: list[np.ndarray], width: int, height: int) -> np.ndarray:
    """A random crop of a random photo resized to (height, width, 3) uint8.

    The photo is turned by a random multiple of 90 degrees, the crop's shorter side is 0.3-1 of the photo's
    (at the output's aspect ratio), its position is random and it is flipped left-right half the time."""
    img = np.rot90(photos[rng.integers(len(photos))], int(rng.integers(4)))
    h, w = img.shape[:2]
    aspect = width / height
    ch = rng.uniform(0.3, 1.0) * min(h, w)
    cw = ch * aspect
    if cw > w:
        cw, ch = w, w / aspect
    if ch > h:
        ch, cw = h, h * aspect
    ch, cw = max(2, min(h, round(ch))), max(2, min(w, round(cw)))
    y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    crop = np.ascontiguousarray(img[y0 : y0 + ch, x0 : x0 + cw])
    interp = cv2.INTER_AREA if cw > width else cv2.INTER_LINEAR
    out = cv2.resize(crop, (width, height), interpolation=interp)
    if rng.random() < 0.5:
        out = out[:, ::-1]
    return np.ascontiguousarray(out, np.uint8).reshape(height, width, 3)
