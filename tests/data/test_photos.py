"""Real photographs: scikit-image's bundled ones load offline, crops are seeded and sized, a user folder adds images."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from rgbtrack.data.photos import BUNDLED_PHOTOS, bundled_photo_dir, photo_crop, photo_library


def test_bundled_photos_load_and_are_real():
    photos = photo_library()
    assert len(photos) >= 10
    assert len(photos) == sum((bundled_photo_dir() / n).is_file() for n in BUNDLED_PHOTOS)
    for p in photos:
        assert p.dtype == np.uint8 and p.ndim == 3 and p.shape[2] == 3 and min(p.shape[:2]) >= 100
        assert p.std() > 10, "a constant image is no photograph"
    # distinct images, not one file read many times
    assert len({(p.shape, int(p[::17, ::13].sum())) for p in photos}) == len(photos)
    assert photo_library() is not photo_library() and photo_library()[0] is photos[0]  # read once per process


def test_crops_are_seeded_and_sized():
    photos = photo_library()
    a = photo_crop(np.random.default_rng(3), photos, 96, 64)
    b = photo_crop(np.random.default_rng(3), photos, 96, 64)
    assert a.shape == (64, 96, 3) and a.dtype == np.uint8 and a.flags.c_contiguous
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(0)
    crops = [photo_crop(rng, photos, 32, 32) for _ in range(8)]
    assert all(c.shape == (32, 32, 3) for c in crops)
    assert len({c.tobytes() for c in crops}) == 8


def test_a_user_folder_adds_its_images(tmp_path):
    img = np.random.default_rng(0).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    Image.fromarray(img).save(tmp_path / "mine.png")
    Image.fromarray(img[..., 0]).save(tmp_path / "grey.jpg")
    photos = photo_library(tmp_path)
    n = len(photo_library())
    assert len(photos) == n + 2
    assert any(p.shape == (40, 50, 3) and np.array_equal(p, img) for p in photos[n:])
    assert all(p.shape == (40, 50, 3) for p in photos[n:])  # the grey one has 3 channels too
    rng = np.random.default_rng(1)
    assert photo_crop(rng, photos[n:], 20, 30).shape == (30, 20, 3)


@pytest.mark.parametrize("case", ["missing", "empty", "unreadable"])
def test_a_bad_folder_is_a_one_line_error(tmp_path, case):
    folder = tmp_path / "photos"
    if case != "missing":
        folder.mkdir()
    if case == "unreadable":
        (folder / "broken.png").write_bytes(b"not a png")
    with pytest.raises(ValueError) as e:
        photo_library(folder)
    msg = str(e.value)
    assert "\n" not in msg and str(folder) in msg
