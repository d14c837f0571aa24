"""What ``python -m rgbtrack.track`` reads: a FoundationPose demo folder, one BOP scene or a video file.

Either way the tracker gets only what it may see: the RGB frames (and depth if present, used only in the
"+ depth" mode), K, the mesh and the FIRST frame's mask. Ground truth of later frames is never opened.
Frames keep their file names: a frame's stem is its id in every output (``ob_in_cam/<stem>.txt``, the
BOP results' im_id).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rgbtrack.data.bop import BopDataset, read_image_bop
from rgbtrack.data.demo_layout import DemoSequence
from rgbtrack.data.io import VIDEO_SUFFIXES, ImageError, VideoFrames, read_image
from rgbtrack.data.layouts import BOP_PATHS, DEMO_PATHS, MM_PER_M, frame_stem, read_cam_K
from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.camera import Intrinsics


class InputError(RgbtrackError):
    """A sequence that cannot be tracked as given; the message names the file."""


@dataclass
class TrackInput:
    """A sequence to track.

    name: for logs; K: (3, 3); stems: (N,) the frames' file stems, their ids in every output; first_mask:
    (H, W) bool; mesh_path and units: the object mesh; scene_id / obj_id: for the BOP results CSV.
    ``rgb(i)`` raises ValueError naming the file for a frame that cannot be decoded.
    """

    name: str
    K: np.ndarray
    stems: list[str]
    first_mask: np.ndarray
    mesh_path: Path
    units: str
    scene_id: int
    obj_id: int
    _rgb: Callable[[int], np.ndarray]
    _depth: Callable[[int], np.ndarray | None]

    def __len__(self) -> int:
        return len(self.stems)

    def im_id(self, i: int) -> int:
        """The BOP results' im_id of frame i: its stem when numeric, else its index."""
        return int(self.stems[i]) if self.stems[i].isdigit() else i

    def rgb(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 of the i-th frame."""
        return self._rgb(i)

    def depth(self, i: int) -> np.ndarray | None:
        """(H, W) float32 metres of the i-th frame, None without depth."""
        return self._depth(i)


def _check_K(K: np.ndarray, rgb: np.ndarray, path: Path) -> np.ndarray:
    """K (3, 3) validated against the frames' size (a cam_K.txt for another resolution fails here)."""
    try:
        Intrinsics(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], width=rgb.shape[1], height=rgb.shape[0])
    except ValueError as e:
        raise InputError(f"{path}: {e}") from None
    return K


MAX_MASK_FRACTION = 0.8  # a first-frame mask covering more of the image is not one object's


def _check_mask(mask: np.ndarray, rgb: np.ndarray, path: Path) -> np.ndarray:
    if mask.shape[:2] != rgb.shape[:2]:
        raise InputError(f"{path}: mask is {mask.shape[1]}x{mask.shape[0]} but the frames are "
                         f"{rgb.shape[1]}x{rgb.shape[0]}")
    mask = mask > 0 if mask.ndim == 2 else np.any(mask > 0, axis=2)
    if not mask.any():
        raise InputError(f"{path}: the first-frame mask is empty")
    what = None
    if mask.mean() > MAX_MASK_FRACTION:
        what = f"covers {mask.mean():.0%} of the image"
    elif mask[0].any() and mask[-1].any() and mask[:, 0].any() and mask[:, -1].any():
        what = "touches all four image borders"
    if what:
        raise InputError(f"{path}: the first-frame mask {what}: not one object's mask (inverted, or a whole-image "
                         f"placeholder?)")
    return mask


def _read_K(path: Path) -> np.ndarray:
    """K (3, 3) from a cam_K.txt; InputError naming the file."""
    try:
        return read_cam_K(path)
    except FileNotFoundError:
        raise InputError(f"{path}: intrinsics missing") from None
    except ValueError as e:  # LayoutError: names the file
        raise InputError(str(e)) from None


def _read_mask(path: Path) -> np.ndarray:
    """The first-frame mask image as stored; InputError naming the file."""
    if not path.is_file():
        raise InputError(f"{path}: first-frame mask missing")
    try:
        return read_image(path)
    except ValueError as e:
        raise InputError(str(e)) from None


def open_demo(seq_dir: Path, units: str, mesh: str | None = None, mask: str | None = None,
              cam_K: str | None = None) -> TrackInput:
    """A FoundationPose demo folder: rgb/*, masks/<first stem>.png, cam_K.txt, mesh/*.obj, optional depth/;
    mesh, mask and cam_K: files that replace the folder's own."""
    K_path = Path(cam_K) if cam_K else seq_dir / DEMO_PATHS["cam_K"]
    _read_K(K_path)  # a one-line error naming the file
    seq = DemoSequence(seq_dir, K_path)
    first = seq.stems[0]
    mask_path = Path(mask) if mask else seq_dir / DEMO_PATHS["mask"].format(stem=first)
    if not mask_path.is_file():
        raise InputError(f"{mask_path}: first-frame mask missing ({DEMO_PATHS['mask'].format(stem=first)})")
    mesh_path = Path(mesh) if mesh else seq.mesh_path
    if mesh_path is None:
        raise InputError(f"{seq_dir / DEMO_PATHS['mesh_dir']}: no .obj mesh")
    try:
        rgb0 = seq.rgb(0)
    except ValueError as e:
        raise InputError(str(e)) from None
    first_mask = _check_mask(_read_mask(mask_path), rgb0, mask_path)
    K = _check_K(seq.K, rgb0, K_path)
    return TrackInput(name=seq_dir.name, K=K, stems=seq.stems, first_mask=first_mask, mesh_path=mesh_path,
                      units=units, scene_id=0, obj_id=1, _rgb=seq.rgb, _depth=seq.depth)


def open_video(path: Path, units: str, mesh: str | None, mask: str | None, cam_K: str | None) -> TrackInput:
    """A video file (mp4, avi, ... as OpenCV decodes them) with its first frame's mask, the intrinsics and the
    mesh given as files. Frames are named by their index (000000, ...)."""
    missing = [k for k, v in (("mask", mask), ("cam_K", cam_K), ("mesh", mesh)) if not v]
    if missing:
        raise InputError(f"{path}: a video needs {', '.join(f'{k}=FILE' for k in missing)} (the first frame's "
                         f"mask, a cam_K.txt, the object's mesh)")
    try:
        video = VideoFrames(path)
        rgb0 = video.frame(0)
    except (ImageError, FileNotFoundError) as e:
        raise InputError(str(e)) from None
    first_mask = _check_mask(_read_mask(Path(mask)), rgb0, Path(mask))
    K = _check_K(_read_K(Path(cam_K)), rgb0, Path(cam_K))
    return TrackInput(name=path.stem, K=K, stems=[frame_stem(i) for i in range(len(video))], first_mask=first_mask,
                      mesh_path=Path(mesh), units=units, scene_id=0, obj_id=1, _rgb=video.frame,
                      _depth=lambda i: None)


def open_bop_scene(scene_path: Path, obj_id: int, mesh: str | None = None) -> TrackInput:
    """One BOP scene folder (DATASET/SPLIT/SCENE): its frames, the first frame's K and the first frame's
    visible mask of ``obj_id``; the mesh is the dataset's PLY (millimetres) unless ``mesh`` is given."""
    ds = BopDataset(scene_path.parent.parent, scene_path.parent.name)
    scene_id = int(scene_path.name)
    im_ids = ds.im_ids(scene_id)
    first = im_ids[0]
    gt_ids = [k for k, g in enumerate(ds.gt(scene_id, first)) if g.obj_id == obj_id]
    if not gt_ids:
        raise InputError(f"{scene_path}: object {obj_id} is not in the first frame")
    mask_path = scene_path / BOP_PATHS["mask_visib"].format(im_id=first, gt_id=gt_ids[0])
    rgb0 = read_image_bop(ds.rgb_path(scene_id, first))
    first_mask = _check_mask(read_image_bop(mask_path), rgb0, mask_path)

    def rgb(i):
        return read_image(ds.rgb_path(scene_id, im_ids[i]))[..., :3]

    def depth(i):
        p = scene_path / BOP_PATHS["depth"].format(im_id=im_ids[i])
        if not p.is_file():
            return None
        scale = ds.camera(scene_id, im_ids[i]).depth_scale
        return read_image_bop(p).astype(np.float32) * np.float32(scale / MM_PER_M)

    return TrackInput(name=f"{scene_path.parent.name}/{scene_path.name}", K=ds.camera(scene_id, first).K,
                      stems=[frame_stem(i) for i in im_ids], first_mask=first_mask,
                      mesh_path=Path(mesh) if mesh else ds.model_path(obj_id),
                      units="mm" if not mesh else "auto", scene_id=scene_id, obj_id=obj_id, _rgb=rgb, _depth=depth)


def open_input(path: str | Path, units: str = "auto", obj_id: int = 1, mesh: str | None = None,
               mask: str | None = None, cam_K: str | None = None) -> TrackInput:
    """A demo folder (has cam_K.txt), a BOP scene (has scene_camera.json) or a video file; InputError otherwise.

    mesh, mask, cam_K: files that replace the folder's own (a video needs all three)."""
    path = Path(path)
    if path.suffix.lower() in VIDEO_SUFFIXES:
        return open_video(path, units, mesh, mask, cam_K)
    if not path.is_dir():
        raise InputError(f"{path}: sequence folder not found (or a video of another type than "
                         f"{', '.join(VIDEO_SUFFIXES)})")
    if (path / BOP_PATHS["scene_camera"]).is_file():
        if mask or cam_K:
            raise InputError(f"{path}: a BOP scene brings its own masks and intrinsics (mask=, cam_K= are for demo "
                             f"folders and videos)")
        return open_bop_scene(path, obj_id, mesh)
    if (path / DEMO_PATHS["cam_K"]).is_file() or (path / DEMO_PATHS["rgb_dir"]).is_dir():
        if not (path / DEMO_PATHS["cam_K"]).is_file() and not cam_K:
            raise InputError(f"{path / DEMO_PATHS['cam_K']}: intrinsics missing")
        return open_demo(path, units, mesh, mask, cam_K)
    raise InputError(f"{path}: neither a demo folder (rgb/, cam_K.txt) nor a BOP scene (scene_camera.json)")
