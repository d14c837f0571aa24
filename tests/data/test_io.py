"""Video files as frame sources: counted once, read forward or back, bad files named in one line."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from rgbtrack.data.io import ImageError, VideoFrames, as_rgb8


def _frames(n=12, hw=(48, 64)):
    """n frames whose frame index is the brightness of a square that moves right (RGB)."""
    out = []
    for i in range(n):
        im = np.zeros((*hw, 3), np.uint8)
        im[10:30, 2 + 3 * i : 22 + 3 * i] = (20 * i, 255 - 20 * i, 128)
        out.append(im)
    return out


@pytest.mark.parametrize("suffix, fourcc", [(".avi", "MJPG"), (".mp4", "mp4v")])
def test_video_frames_are_read_in_order_and_back(tmp_path, suffix, fourcc):
    path = tmp_path / f"clip{suffix}"
    frames = _frames()
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30.0, (64, 48))
    for im in frames:
        w.write(im[..., ::-1])
    w.release()
    video = VideoFrames(path)
    assert len(video) == len(frames)
    for i in (0, 1, 5, 5, 11, 2):  # forward, the same again, back
        im = video.frame(i)
        assert im.shape == (48, 64, 3) and im.dtype == np.uint8
        err = np.abs(im.astype(int) - frames[i]).mean(axis=(0, 1))
        assert err.max() < 12, (i, err)  # lossy codecs: close to frame i, far from its neighbours
        other = frames[i + 1 if i < 11 else i - 1]
        assert np.abs(im.astype(int) - other).mean() > np.abs(im.astype(int) - frames[i]).mean()
    with pytest.raises(IndexError):
        video.frame(12)


def test_bad_video_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such video"):
        VideoFrames(tmp_path / "none.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video" * 100)
    with pytest.raises(ImageError, match="junk.mp4"):
        VideoFrames(junk)


def test_frames_as_cameras_give_them_become_8_bit_rgb():
    rgb = np.random.default_rng(0).integers(0, 256, (6, 8, 3), dtype=np.uint8)
    np.testing.assert_array_equal(as_rgb8(rgb, "f"), rgb)
    np.testing.assert_array_equal(as_rgb8(rgb[..., ::-1], "f", order="bgr"), rgb)  # cv2.VideoCapture's order
    rgba = np.concatenate([rgb, np.full((6, 8, 1), 255, np.uint8)], axis=2)
    np.testing.assert_array_equal(as_rgb8(rgba, "f"), rgb)
    np.testing.assert_array_equal(as_rgb8(rgba[..., [2, 1, 0, 3]], "f", order="bgr"), rgb)  # BGRA
    np.testing.assert_array_equal(as_rgb8(rgb.astype(np.uint16) * 257, "f"), rgb)  # 16-bit
    grey = rgb[..., 0]
    for g in (grey, grey[..., None]):
        out = as_rgb8(g, "f")
        assert out.shape == (6, 8, 3) and out.dtype == np.uint8 and (out == grey[..., None]).all()
    for bad, what in ((rgb.astype(np.float32), "float32 (6, 8, 3)"), (rgb[..., :2], "uint8 (6, 8, 2)"),
                      (rgb[None], "uint8 (1, 6, 8, 3)"), (np.zeros((0, 8, 3), np.uint8), "uint8 (0, 8, 3)")):
        with pytest.raises(ValueError, match=rf"^frame 12: expected an 8- or 16-bit grey .* got {re.escape(what)}"):
            as_rgb8(bad, "frame 12")
