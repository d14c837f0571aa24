"""What ``python -m rgbtrack.track`` reads: a FoundationPose demo folder, one BOP scene or a video file.

Either way the tracker gets only what it may see: the RGB frames (and depth if present, used only in the
"+ depth" mode), K, the mesh and the FIRST frame's mask of each object. Ground truth of later frames is
never opened. Several objects come as masks/<first stem>_<name>.png with mesh/<name>.obj in a demo folder,
or as lists of files (``mask=[a.png,b.png] mesh=[a.obj,b.obj]``).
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
from rgbtrack.data.io import VIDEO_SUFFIXES, ImageError, VideoFrames, as_rgb8, read_image
from rgbtrack.data.layouts import BOP_PATHS, DEMO_PATHS, MM_PER_M, frame_stem, read_cam_K
from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.camera import Intrinsics


class InputError(RgbtrackError):
    """A sequence that cannot be tracked as given; the message names the file."""


AUTO_MASK = "auto"  # mask=auto: the first-frame mask comes from the bundle's detector (rgbtrack.infer.pipeline)


@dataclass
class TrackObject:
    """One object of a sequence: name (its output subfolder when there are several), first_mask (H, W)
    bool (None with mask=auto until the detector gives it), mesh_path and units (the mesh file's), obj_id
    (the BOP results CSV's)."""

    name: str
    first_mask: np.ndarray | None
    mesh_path: Path
    units: str
    obj_id: int


@dataclass
class TrackInput:
    """A sequence to track.

    name: for logs; K: (3, 3); stems: (N,) the frames' file stems, their ids in every output; objects: what
    to track, each with its first-frame mask and mesh; scene_id: for the BOP results CSV.
    ``rgb(i)`` raises ValueError naming the file for a frame that cannot be decoded.
    """

    name: str
    K: np.ndarray
    stems: list[str]
    objects: list[TrackObject]
    scene_id: int
    _rgb: Callable[[int], np.ndarray]
    _depth: Callable[[int], np.ndarray | None]

    def __len__(self) -> int:
        return len(self.stems)

    # The first object's, for the one-object code paths (scale recovery, scripts).
    @property
    def first_mask(self) -> np.ndarray:
        return self.objects[0].first_mask

    @property
    def mesh_path(self) -> Path:
        return self.objects[0].mesh_path

    @property
    def units(self) -> str:
        return self.objects[0].units

    @property
    def obj_id(self) -> int:
        return self.objects[0].obj_id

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


def _as_list(files) -> list[str]:
    """A config value naming one file or several (a list, or Hydra's ListConfig) -> their paths as strings;
    [] for none."""
    if not files:
        return []
    return [str(files)] if isinstance(files, (str, Path)) else [str(f) for f in files]


def _named_objects(where: Path, masks: list[str], meshes: list[str], rgb0: np.ndarray, units: str
                   ) -> list[TrackObject]:
    """Objects from files given as lists (one mask and one mesh each, named by the mask's stem)."""
    if masks == [AUTO_MASK]:
        if len(meshes) != 1:
            raise InputError(f"{where}: mask=auto finds one object; give one mesh=, not {len(meshes)}")
        return [TrackObject(where.stem, None, Path(meshes[0]), units, 1)]
    if len(masks) != len(meshes):
        raise InputError(f"{where}: {len(masks)} masks but {len(meshes)} meshes (give one mesh= per mask=)")
    names = [Path(m).stem for m in masks]
    if len(set(names)) != len(names):
        raise InputError(f"{where}: two masks share the name {names} (each object's output is named by its mask)")
    return [TrackObject(name, _check_mask(_read_mask(Path(mask)), rgb0, Path(mask)), Path(mesh), units, k + 1)
            for k, (name, mask, mesh) in enumerate(zip(names, masks, meshes, strict=True))]


def _demo_objects(seq: DemoSequence, rgb0: np.ndarray, units: str, mesh: list[str], mask: list[str]
                  ) -> list[TrackObject]:
    """The demo folder's objects: masks/<first>.png and its mesh, or masks/<first>_<name>.png each with
    mesh/<name>.obj; files given as mesh= / mask= replace them."""
    seq_dir, first = seq.seq_dir, seq.stems[0]
    single = seq_dir / DEMO_PATHS["mask"].format(stem=first)
    if len(mask) > 1 or len(mesh) > 1 or (mask == [AUTO_MASK] and mesh):
        return _named_objects(seq_dir, mask, mesh, rgb0, units)
    if mask == [AUTO_MASK]:
        if seq.mesh_path is None:
            raise InputError(f"{seq_dir / DEMO_PATHS['mesh_dir']}: no .obj mesh")
        return [TrackObject(seq_dir.name, None, seq.mesh_path, units, 1)]
    named = sorted(seq_dir.glob(DEMO_PATHS["object_mask"].format(stem=first, name="*")))
    if mask or single.is_file() or not named:
        mask_path = Path(mask[0]) if mask else single
        if not mask_path.is_file():
            raise InputError(f"{mask_path}: first-frame mask missing ({DEMO_PATHS['mask'].format(stem=first)})")
        mesh_path = Path(mesh[0]) if mesh else seq.mesh_path
        if mesh_path is None:
            raise InputError(f"{seq_dir / DEMO_PATHS['mesh_dir']}: no .obj mesh")
        return [TrackObject(seq_dir.name, _check_mask(_read_mask(mask_path), rgb0, mask_path), mesh_path, units, 1)]
    if mesh:
        raise InputError(f"{seq_dir}: mesh= names one mesh but the folder has {len(named)} objects "
                         f"({DEMO_PATHS['object_mask'].format(stem=first, name='<name>')}); give mask=[...] mesh=[...]")
    prefix = len(f"{first}_")
    names = [p.stem[prefix:] for p in named]
    meshes = [seq_dir / DEMO_PATHS["object_mesh"].format(name=n) for n in names]
    for m in meshes:
        if not m.is_file():
            mask = seq_dir / DEMO_PATHS["object_mask"].format(stem=first, name=m.stem)
            raise InputError(f"{m}: mesh missing for the object of {mask}")
    return [TrackObject(n, _check_mask(_read_mask(p), rgb0, p), m, units, k + 1)
            for k, (n, p, m) in enumerate(zip(names, named, meshes, strict=True))]


def open_demo(seq_dir: Path, units: str, mesh=None, mask=None, cam_K: str | None = None) -> TrackInput:
    """A FoundationPose demo folder: rgb/*, masks/<first stem>.png (or masks/<first stem>_<name>.png, one per
    object, each with mesh/<name>.obj), cam_K.txt, mesh/*.obj, optional depth/; mesh, mask (a file or a list
    of files) and cam_K: files that replace the folder's own."""
    K_path = Path(cam_K) if cam_K else seq_dir / DEMO_PATHS["cam_K"]
    _read_K(K_path)  # a one-line error naming the file
    seq = DemoSequence(seq_dir, K_path)
    try:
        rgb0 = seq.rgb(0)
    except ValueError as e:
        raise InputError(str(e)) from None
    objects = _demo_objects(seq, rgb0, units, _as_list(mesh), _as_list(mask))
    K = _check_K(seq.K, rgb0, K_path)
    return TrackInput(name=seq_dir.name, K=K, stems=seq.stems, objects=objects, scene_id=0, _rgb=seq.rgb,
                      _depth=seq.depth)


def open_video(path: Path, units: str, mesh, mask, cam_K: str | None) -> TrackInput:
    """A video file (mp4, avi, ... as OpenCV decodes them) with its first frame's mask (or a list, one per
    object), the intrinsics and the mesh (or a list) given as files. Frames are named by their index."""
    missing = [k for k, v in (("mask", mask), ("cam_K", cam_K), ("mesh", mesh)) if not v]
    if missing:
        raise InputError(f"{path}: a video needs {', '.join(f'{k}=FILE' for k in missing)} (the first frame's "
                         f"mask, a cam_K.txt, the object's mesh)")
    try:
        video = VideoFrames(path)
        rgb0 = video.frame(0)
    except (ImageError, FileNotFoundError) as e:
        raise InputError(str(e)) from None
    objects = _named_objects(path, _as_list(mask), _as_list(mesh), rgb0, units)
    if len(objects) == 1:
        objects[0].name = path.stem
    K = _check_K(_read_K(Path(cam_K)), rgb0, Path(cam_K))
    return TrackInput(name=path.stem, K=K, stems=[frame_stem(i) for i in range(len(video))], objects=objects,
                      scene_id=0, _rgb=video.frame, _depth=lambda i: None)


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
        path = ds.rgb_path(scene_id, im_ids[i])
        return as_rgb8(read_image(path), str(path))

    def depth(i):
        p = scene_path / BOP_PATHS["depth"].format(im_id=im_ids[i])
        if not p.is_file():
            return None
        scale = ds.camera(scene_id, im_ids[i]).depth_scale
        return read_image_bop(p).astype(np.float32) * np.float32(scale / MM_PER_M)

    obj = TrackObject(f"obj_{obj_id:06d}", first_mask, Path(mesh) if mesh else ds.model_path(obj_id),
                      "mm" if not mesh else "auto", obj_id)
    return TrackInput(name=f"{scene_path.parent.name}/{scene_path.name}", K=ds.camera(scene_id, first).K,
                      stems=[frame_stem(i) for i in im_ids], objects=[obj], scene_id=scene_id, _rgb=rgb,
                      _depth=depth)


def open_input(path: str | Path, units: str = "auto", obj_id: int = 1, mesh=None, mask=None,
               cam_K: str | None = None) -> TrackInput:
    """A demo folder (has cam_K.txt), a BOP scene (has scene_camera.json) or a video file; InputError otherwise.

    mesh, mask, cam_K: files that replace the folder's own (a video needs all three); mesh and mask may be
    lists of files of the same length, one object each."""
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
        if len(_as_list(mesh)) > 1:
            raise InputError(f"{path}: a BOP scene is tracked one object at a time (obj_id=)")
        return open_bop_scene(path, obj_id, (_as_list(mesh) or [None])[0])
    if (path / DEMO_PATHS["cam_K"]).is_file() or (path / DEMO_PATHS["rgb_dir"]).is_dir():
        if not (path / DEMO_PATHS["cam_K"]).is_file() and not cam_K:
            raise InputError(f"{path / DEMO_PATHS['cam_K']}: intrinsics missing")
        return open_demo(path, units, mesh, mask, cam_K)
    raise InputError(f"{path}: neither a demo folder (rgb/, cam_K.txt) nor a BOP scene (scene_camera.json)")
