"""Atomic file writes and image reads shared by every writer in rgbtrack.

A reader (or a resumed run) never sees a half-written file: data goes to a temp file in the same directory,
then ``os.replace`` swaps it in, which is atomic on POSIX within one file system. Whole folders (a BOP scene)
are built in a temp folder next to their final place and renamed on success (``atomic_dir``).

Temp names are ``.tmp-<final name>-<pid>`` (folders) and ``.tmp-<final name>-<pid>.<random>`` (files), so
``remove_stale_tmp`` can tell the leftovers of killed runs from those of live processes.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from rgbtrack.errors import RgbtrackError

TMP_PREFIX = ".tmp-"
# The pid is the last "-<digits>" group; the random suffix of temp files is hex.
_TMP_RE = re.compile(r"^\.tmp-.+-(\d+)(?:\.[0-9a-f]+)?$")
# What encode_image can write (rgbtrack.data.layouts.IMAGE_SUFFIXES lists what the readers accept).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _tmp_prefix(final: Path) -> str:
    return f"{TMP_PREFIX}{final.name}-{os.getpid()}"


def _create_tmp(path: Path) -> tuple[int, Path]:
    # os.open with mode 0o666 keeps the umask permissions a plain open() would give (mkstemp forces 0600)
    while True:
        tmp = path.parent / f"{_tmp_prefix(path)}.{secrets.token_hex(4)}"
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:
            continue


def write_bytes_atomic(path: str | os.PathLike, data: bytes, fsync: bool = False) -> Path:
    """Writes ``data`` to ``path`` atomically (temp file in the same folder + os.replace).

    Args:
        path: destination; its parent folders are created.
        data: the bytes to write.
        fsync: flush to disk before the rename (survives power loss, slower).
    Returns:
        The destination path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_tmp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def _json_default(obj):
    # numpy scalars and arrays show up in every info dict; write them as plain numbers and lists.
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def dumps_json(obj) -> str:
    """JSON text in the BOP style: one line per top-level entry, compact values; NaN/inf are refused.

    Args:
        obj: a dict (keys are converted to strings), list or plain value; numpy values are allowed.
    """

    def dump(v) -> str:
        return json.dumps(v, sort_keys=True, default=_json_default, allow_nan=False)

    if isinstance(obj, dict):
        lines = [f"  {json.dumps(str(k))}: {dump(v)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(lines) + "\n}\n" if lines else "{}\n"
    if isinstance(obj, list):
        lines = [f"  {dump(v)}" for v in obj]
        return "[\n" + ",\n".join(lines) + "\n]\n" if lines else "[]\n"
    return dump(obj) + "\n"


def write_json_atomic(path: str | os.PathLike, obj, fsync: bool = False) -> Path:
    """Writes ``obj`` as BOP-style JSON (see ``dumps_json``) atomically.

    Raises:
        ValueError: the content holds NaN/inf or a type JSON cannot hold (message names the file).
    """
    path = Path(path)
    try:
        text = dumps_json(obj)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{path.name}: cannot write JSON ({e}) to {path}") from e
    return write_bytes_atomic(path, text.encode("utf-8"), fsync=fsync)


def encode_image(suffix: str, array: np.ndarray, jpeg_quality: int = 95) -> bytes:
    """Encodes an image for a file with this suffix.

    Args:
        suffix: one of IMAGE_SUFFIXES.
        array: (H, W, 3) uint8 RGB, (H, W, 4) uint8 RGBA, (H, W) uint8 grey, (H, W) uint16 (PNG only,
            e.g. depth) or (H, W) bool mask (PNG: a 1-bit PNG, read back as 0/255 uint8 by OpenCV and
            Pillow's "L"; other formats: 0/255 uint8).
        jpeg_quality: 0..100, JPEG only.
    Returns:
        The encoded file content.
    """
    suffix = suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise ValueError(f"unsupported image suffix {suffix!r}, expected one of {IMAGE_SUFFIXES}")
    a = np.asarray(array)
    mask = a.dtype == bool
    if mask:
        a = a.astype(np.uint8) * 255
    if a.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"image dtype must be uint8, uint16 or bool, got {a.dtype}")
    if a.dtype == np.uint16 and (suffix != ".png" or a.ndim != 2):
        raise ValueError(f"uint16 images must be single-channel PNG, got shape {a.shape} for {suffix}")
    if a.ndim == 3 and a.shape[2] == 3:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)
    elif a.ndim == 3 and a.shape[2] == 4:
        a = cv2.cvtColor(a, cv2.COLOR_RGBA2BGRA)
    elif a.ndim != 2:
        raise ValueError(f"image shape must be (H, W), (H, W, 3) or (H, W, 4), got {a.shape}")
    # PNG level 1 with the SUB filter: depth encodes 2-4x faster than with libpng's adaptive choice of
    # filters, no larger; 1-bit masks encode ~5x faster again than 8-bit ones
    if suffix != ".png":
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
    else:
        params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
        params += [cv2.IMWRITE_PNG_BILEVEL, 1] if mask else []
    ok, buf = cv2.imencode(suffix, np.ascontiguousarray(a), params)
    if not ok:
        raise ValueError(f"cv2.imencode failed for a {a.dtype} {a.shape} image as {suffix}")
    return buf.tobytes()


def write_image_atomic(
    path: str | os.PathLike, array: np.ndarray, jpeg_quality: int = 95, fsync: bool = False
) -> Path:
    """Writes an image atomically, its format chosen by the suffix of ``path`` (see ``encode_image``).

    Raises:
        ValueError: unsupported suffix, dtype or shape (message names the file).
    """
    path = Path(path)
    try:
        data = encode_image(path.suffix, array, jpeg_quality)
    except ValueError as e:
        raise ValueError(f"{path.name}: {e} ({path})") from e
    return write_bytes_atomic(path, data, fsync=fsync)


class ImageError(RgbtrackError):
    """An image file that cannot be decoded; the message names it."""


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Reads an image as stored: colour as RGB(A) uint8, grey as (H, W) uint8 or uint16.

    Returns:
        (H, W, 3) / (H, W, 4) RGB(A) or (H, W) array, dtype as in the file.
    Raises:
        FileNotFoundError: no such file.
        ImageError: the file cannot be decoded (truncated, corrupt, not an image).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path.name}: no such image file {path}")
    im = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_UNCHANGED)
    if im is None:
        raise ImageError(f"{path}: cannot decode image (truncated, corrupt or not an image)")
    if im.ndim == 3 and im.shape[2] == 3:
        return cv2.cvtColor(im, cv2.COLOR_BGR2RGB)
    if im.ndim == 3 and im.shape[2] == 4:
        return cv2.cvtColor(im, cv2.COLOR_BGRA2RGBA)
    return im


def as_rgb8(frame: np.ndarray, where: str, order: str = "rgb") -> np.ndarray:
    """A frame as cameras give it -> (H, W, 3) uint8 RGB: grey (H, W) or (H, W, 1) is repeated, a fourth
    channel (alpha) dropped, 16-bit values scaled to 8 bits; ``order`` "bgr" for OpenCV's channel order
    (``cv2.VideoCapture``, ``cv2.imread``). ValueError naming ``where`` (a file or "frame 12") otherwise."""
    if order not in ("rgb", "bgr"):
        raise ValueError(f"{where}: channel order must be 'rgb' or 'bgr', got {order!r}")
    im = np.asarray(frame)
    if im.dtype == np.uint16:
        im = (im >> 8).astype(np.uint8)
    if im.dtype != np.uint8 or im.ndim not in (2, 3) or (im.ndim == 3 and im.shape[2] not in (1, 3, 4)) \
            or min(im.shape[:2]) == 0:
        raise ValueError(f"{where}: expected an 8- or 16-bit grey (H, W), RGB (H, W, 3) or RGBA (H, W, 4) image, "
                         f"got {im.dtype} {im.shape}")
    if im.ndim == 2 or im.shape[2] == 1:
        return np.repeat(im.reshape(*im.shape[:2], 1), 3, axis=2)
    im = im[..., :3]
    return np.ascontiguousarray(im[..., ::-1] if order == "bgr" else im)


VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")


class VideoFrames:
    """The frames of a video file (OpenCV's decoder), read in order; ``frame(i)`` -> (H, W, 3) uint8 RGB.

    The frames are counted once on open (containers' frame counts are often wrong). Reading forward is
    sequential; asking for an earlier frame re-opens the file.
    Raises ImageError naming the file when it cannot be opened or holds no frame.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such video file")
        cap = self._open()
        n = 0
        while cap.grab():
            n += 1
        cap.release()
        if n == 0:
            raise ImageError(f"{self.path}: no frame could be decoded (corrupt, or a codec OpenCV lacks)")
        self.n = n
        self._cap, self._next, self._last = None, 0, None

    def _open(self) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise ImageError(f"{self.path}: cannot open video (corrupt, or a format OpenCV cannot read)")
        return cap

    def __len__(self) -> int:
        return self.n

    def frame(self, i: int) -> np.ndarray:
        if not 0 <= i < self.n:
            raise IndexError(f"{self.path}: frame {i} of {self.n}")
        if self._last is not None and i == self._next - 1:
            return self._last
        if self._cap is None or i < self._next:
            if self._cap is not None:
                self._cap.release()
            self._cap, self._next = self._open(), 0
        while self._next <= i:
            ok, im = self._cap.read()
            self._next += 1  # a frame that fails to decode still takes its place
            if not ok:
                raise ImageError(f"{self.path}: frame {self._next - 1} cannot be decoded")
        self._last = cv2.cvtColor(im, cv2.COLOR_BGR2RGB)
        return self._last


@contextlib.contextmanager
def atomic_dir(final_dir: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Builds a folder under a temp name and renames it to ``final_dir`` only if the block succeeds.

    Usage::

        with atomic_dir(root / "train_pbr" / "000003") as tmp:
            write_scene(tmp)

    Args:
        final_dir: the folder to create; its parent is created.
        overwrite: replace an existing ``final_dir`` (else FileExistsError before anything is written).
    Yields:
        The temp folder ``.tmp-<final name>-<pid>`` next to ``final_dir``; removed if the block raises.
    """
    final_dir = Path(final_dir)
    if final_dir.exists() and not overwrite:
        raise FileExistsError(f"{final_dir.name}: already exists, not overwriting {final_dir}")
    final_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = final_dir.parent / _tmp_prefix(final_dir)
    shutil.rmtree(tmp, ignore_errors=True)  # a leftover of an earlier process with our pid
    tmp.mkdir()
    try:
        yield tmp
        if final_dir.exists():
            # rename the old folder away first: os.replace cannot replace a non-empty folder
            old = final_dir.parent / _tmp_prefix(final_dir.with_name(final_dir.name + ".old"))
            os.replace(final_dir, old)
            os.replace(tmp, final_dir)
            shutil.rmtree(old)
        else:
            os.replace(tmp, final_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def remove_stale_tmp(parent: str | os.PathLike) -> list[Path]:
    """Removes temp files/folders in ``parent`` left by killed runs (their pid is no longer alive).

    Temps of live processes, this one included, are kept. A missing ``parent`` is not an error.

    Returns:
        The removed paths.
    """
    parent = Path(parent)
    if not parent.is_dir():
        return []
    removed = []
    for p in sorted(parent.iterdir()):
        m = _TMP_RE.match(p.name)
        if m is None or _pid_alive(int(m.group(1))):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        removed.append(p)
    return removed
