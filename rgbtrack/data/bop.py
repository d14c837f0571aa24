"""The BOP dataset layout (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md).

Inside rgbtrack everything is in metres; millimetres exist only in the files, converted here on write and
read. Poses are ``T_cam_obj`` (4, 4), mapping object points to OpenCV camera points. The GT info fields
(bboxes, pixel counts, visible fraction) follow bop_toolkit's ``scripts/calc_gt_info.py``.

Layout (all paths come from ``rgbtrack.data.layouts.BOP_PATHS``)::

    models/models_info.json, models/obj_000001.ply                      (mm)
    {split}/{scene_id:06d}/rgb/{im_id:06d}.jpg|.png
    {split}/{scene_id:06d}/depth/{im_id:06d}.png                        (uint16, mm = value * depth_scale)
    {split}/{scene_id:06d}/mask/{im_id:06d}_{gt_id:06d}.png             (amodal silhouette)
    {split}/{scene_id:06d}/mask_visib/{im_id:06d}_{gt_id:06d}.png
    {split}/{scene_id:06d}/scene_gt.json, scene_camera.json, scene_gt_info.json
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import trimesh

from rgbtrack.data.io import read_image, write_bytes_atomic, write_image_atomic, write_json_atomic
from rgbtrack.data.layouts import BOP_PATHS, BOP_RGB_EXTS, BOP_TRAIN_SPLIT, MM_PER_M
from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.masks import mask_box
from rgbtrack.geometry.se3 import make_T

# models_info fields that are lengths (converted mm <-> m).
_INFO_LENGTHS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


class BopFormatError(RgbtrackError):
    """A BOP file that is missing or malformed; the one-line message names the file and the problem."""


@dataclass
class CameraInfo:
    """Camera of one image.

    Attributes:
        K: (3, 3) intrinsics (OpenCV).
        depth_scale: depth PNG value * depth_scale = depth in mm.
        T_cam_world: (4, 4) world-to-camera transform in metres, or None when the dataset has none.
    """

    K: np.ndarray
    depth_scale: float = 1.0
    T_cam_world: np.ndarray | None = None


@dataclass
class GTPose:
    """One annotated object instance: ``T_cam_obj`` (4, 4), metres."""

    obj_id: int
    T_cam_obj: np.ndarray


@dataclass
class GTInfo:
    """bop_toolkit's per-instance GT info.

    Attributes:
        bbox_obj: [x, y, w, h] of the amodal mask (w = x_max - x_min, as bop_toolkit), [-1]*4 if invisible.
        bbox_visib: [x, y, w, h] of the visible mask, [-1]*4 when empty.
        px_count_all: pixels of the amodal mask.
        px_count_valid: pixels of the amodal mask with a valid (non-zero) depth.
        px_count_visib: pixels of the visible mask.
        visib_fract: px_count_visib / px_count_all, 0 when px_count_all is 0.
    """

    bbox_obj: list[int]
    bbox_visib: list[int]
    px_count_all: int
    px_count_valid: int
    px_count_visib: int
    visib_fract: float


@dataclass
class BopFrame:
    """One image of a BOP scene with all its annotations.

    Attributes:
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 metres, 0 = no depth.
        gts, infos: one entry per instance, in file order (gt_id).
        masks, masks_visib: (N, H, W) bool amodal / visible masks of the N instances.
    """

    scene_id: int
    im_id: int
    rgb: np.ndarray
    depth: np.ndarray
    camera: CameraInfo
    gts: list[GTPose]
    masks: np.ndarray
    masks_visib: np.ndarray
    infos: list[GTInfo]


def scene_dir(root: str | os.PathLike, split: str, scene_id: int) -> Path:
    """Folder of one scene: ``root/{split}/{scene_id:06d}``."""
    return Path(root) / BOP_PATHS["scene_dir"].format(split=split, scene_id=scene_id)


def calc_2d_bbox(mask: np.ndarray) -> list[int]:
    """[x, y, w, h] of the True pixels of an (H, W) mask; w = x_max - x_min (bop_toolkit); [-1]*4 if empty."""
    box = mask_box(mask)
    if box is None:
        return [-1, -1, -1, -1]
    x0, y0, x1, y1 = (int(v) for v in box)
    return [x0, y0, x1 - x0, y1 - y0]


def calc_gt_info(mask: np.ndarray, mask_visib: np.ndarray, depth: np.ndarray) -> GTInfo:
    """GT info of one instance, as bop_toolkit's calc_gt_info.py computes it.

    Masks cover the image only, so truncated parts outside it are not counted.

    Args:
        mask: (H, W) bool amodal silhouette.
        mask_visib: (H, W) bool visible part.
        depth: (H, W) depth (any unit), 0 = no measurement.
    """
    mask, mask_visib = np.asarray(mask, bool), np.asarray(mask_visib, bool)
    px_all, px_visib = int(mask.sum()), int(mask_visib.sum())
    px_valid = int(np.count_nonzero(np.asarray(depth)[mask] > 0))
    # bop_toolkit reports no object bbox for instances with no visible pixel.
    bbox_obj = calc_2d_bbox(mask) if px_visib > 0 else [-1, -1, -1, -1]
    return GTInfo(
        bbox_obj=bbox_obj,
        bbox_visib=calc_2d_bbox(mask_visib),
        px_count_all=px_all,
        px_count_valid=px_valid,
        px_count_visib=px_visib,
        visib_fract=px_visib / px_all if px_all > 0 else 0.0,
    )


def depth_to_png(depth_m: np.ndarray, depth_scale: float, name: str = "depth") -> np.ndarray:
    """(H, W) depth in metres -> uint16 BOP depth (mm / depth_scale, rounded; 0 stays 0).

    Raises:
        ValueError: negative or non-finite depth, or depth too large for uint16 at this scale.
    """
    # float32 holds every uint16 value exactly; two reductions check the range (NaN fails both comparisons)
    d = np.asarray(depth_m, np.float32)
    lo, hi = (float(d.min()), float(d.max())) if d.size else (0.0, 0.0)
    if not (lo >= 0 and np.isfinite(hi)):
        raise ValueError(f"{name}: depth must be finite and >= 0 metres (0 = no depth)")
    limit = np.iinfo(np.uint16).max * depth_scale / MM_PER_M
    if hi * MM_PER_M / depth_scale >= np.iinfo(np.uint16).max + 0.5:
        raise ValueError(f"{name}: depth {hi:.3f} m overflows uint16 at depth_scale {depth_scale} (max {limit:.3f} m)")
    v = d * np.float32(MM_PER_M / depth_scale)
    return np.rint(v, out=v).astype(np.uint16)


def _pose_to_json(gt: GTPose) -> dict:
    T = np.asarray(gt.T_cam_obj, np.float64)
    return {
        "cam_R_m2c": T[:3, :3].reshape(-1).tolist(),
        "cam_t_m2c": (T[:3, 3] * MM_PER_M).tolist(),
        "obj_id": int(gt.obj_id),
    }


def _camera_to_json(cam: CameraInfo) -> dict:
    out = {"cam_K": np.asarray(cam.K, np.float64).reshape(-1).tolist(), "depth_scale": float(cam.depth_scale)}
    if cam.T_cam_world is not None:
        T = np.asarray(cam.T_cam_world, np.float64)
        out["cam_R_w2c"] = T[:3, :3].reshape(-1).tolist()
        out["cam_t_w2c"] = (T[:3, 3] * MM_PER_M).tolist()
    return out


def _info_to_json(info: GTInfo) -> dict:
    return {
        "bbox_obj": [int(v) for v in info.bbox_obj],
        "bbox_visib": [int(v) for v in info.bbox_visib],
        "px_count_all": int(info.px_count_all),
        "px_count_valid": int(info.px_count_valid),
        "px_count_visib": int(info.px_count_visib),
        "visib_fract": float(info.visib_fract),
    }


def _Rt_mm_to_T(R: list, t_mm: list) -> np.ndarray:
    return make_T(np.asarray(R, np.float64).reshape(3, 3), np.asarray(t_mm, np.float64).reshape(3) / MM_PER_M)


class BopSceneWriter:
    """Writes one BOP scene: images as frames come, the three scene JSONs on ``close``.

    Usage::

        with BopSceneWriter(scene_dir(root, "train_pbr", 0)) as w:
            w.add_frame(0, rgb, depth_m, CameraInfo(K), gts, masks, masks_visib)

    Args:
        scene_dir: the scene folder (created).
        rgb_ext: ".jpg" (BOP PBR) or ".png" (lossless).
        jpeg_quality: 0..100 for ".jpg".
        depth_scale: depth PNG value * depth_scale = mm; 0.1 stores up to 6.5 m at 0.1 mm.
    """

    def __init__(
        self,
        scene_dir: str | os.PathLike,
        rgb_ext: str = ".jpg",
        jpeg_quality: int = 95,
        depth_scale: float = 0.1,
    ):
        if rgb_ext not in BOP_RGB_EXTS:
            raise ValueError(f"rgb_ext must be one of {BOP_RGB_EXTS}, got {rgb_ext!r}")
        if not depth_scale > 0:
            raise ValueError(f"depth_scale must be > 0, got {depth_scale}")
        self.scene_dir = Path(scene_dir)
        self.rgb_ext = rgb_ext
        self.jpeg_quality = jpeg_quality
        self.depth_scale = float(depth_scale)
        self._scene_gt: dict[int, list] = {}
        self._scene_camera: dict[int, dict] = {}
        self._scene_gt_info: dict[int, list] = {}

    def __enter__(self) -> BopSceneWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # a failed scene gets no JSONs, so it never looks complete
        if exc_type is None:
            self.close()

    def add_frame(
        self,
        im_id: int,
        rgb: np.ndarray,
        depth_m: np.ndarray,
        camera: CameraInfo,
        gts: list[GTPose],
        masks: np.ndarray,
        masks_visib: np.ndarray,
    ) -> list[GTInfo]:
        """Writes the images of one frame and records its annotations.

        Args:
            im_id: image id, unique in the scene.
            rgb: (H, W, 3) uint8.
            depth_m: (H, W) metres, 0 = no depth.
            camera: intrinsics and optional T_cam_world; its depth_scale is replaced by the writer's.
            gts: N instances.
            masks, masks_visib: (N, H, W) bool amodal / visible masks.
        Returns:
            The N computed GTInfo.
        """
        im_id = int(im_id)
        if im_id in self._scene_gt:
            raise ValueError(f"{self.scene_dir}: frame {im_id} added twice")
        rgb = np.asarray(rgb)
        h, w = rgb.shape[:2]
        if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"frame {im_id}: rgb must be (H, W, 3) uint8, got {rgb.dtype} {rgb.shape}")
        masks, masks_visib = np.asarray(masks, bool), np.asarray(masks_visib, bool)
        n = len(gts)
        for name, a in (("depth_m", np.asarray(depth_m)), ("masks", masks), ("masks_visib", masks_visib)):
            want = (h, w) if name == "depth_m" else (n, h, w)
            if a.shape != want:
                raise ValueError(f"frame {im_id}: {name} must have shape {want}, got {a.shape}")

        depth_path = self.scene_dir / BOP_PATHS["depth"].format(im_id=im_id)
        depth_png = depth_to_png(depth_m, self.depth_scale, name=str(depth_path))
        fmt = {"im_id": im_id, "ext": self.rgb_ext}
        write_image_atomic(self.scene_dir / BOP_PATHS["rgb"].format(**fmt), rgb, self.jpeg_quality)
        write_image_atomic(depth_path, depth_png)
        infos = []
        for gt_id in range(n):
            for key, m in (("mask", masks[gt_id]), ("mask_visib", masks_visib[gt_id])):
                write_image_atomic(self.scene_dir / BOP_PATHS[key].format(im_id=im_id, gt_id=gt_id), m)
            infos.append(calc_gt_info(masks[gt_id], masks_visib[gt_id], depth_png))

        self._scene_gt[im_id] = [_pose_to_json(g) for g in gts]
        self._scene_camera[im_id] = _camera_to_json(replace(camera, depth_scale=self.depth_scale))
        self._scene_gt_info[im_id] = [_info_to_json(i) for i in infos]
        return infos

    def close(self) -> None:
        """Writes scene_gt.json, scene_camera.json and scene_gt_info.json atomically, frames sorted by id."""
        for key, content in (
            ("scene_gt", self._scene_gt),
            ("scene_camera", self._scene_camera),
            ("scene_gt_info", self._scene_gt_info),
        ):
            write_json_atomic(self.scene_dir / BOP_PATHS[key], dict(sorted(content.items())))


def models_info_to_mm(info: dict) -> dict:
    """One object's models_info from metres (symmetries as (4, 4) / {axis, offset} arrays) to BOP JSON mm."""
    out = {k: float(info[k]) * MM_PER_M for k in _INFO_LENGTHS}
    if len(info.get("symmetries_discrete", ())):
        syms = []
        for T in info["symmetries_discrete"]:
            T = np.array(T, np.float64).reshape(4, 4)
            T[:3, 3] *= MM_PER_M
            syms.append(T.reshape(-1).tolist())
        out["symmetries_discrete"] = syms
    if len(info.get("symmetries_continuous", ())):
        out["symmetries_continuous"] = [
            {
                "axis": np.asarray(s["axis"], np.float64).reshape(3).tolist(),
                "offset": (np.asarray(s["offset"], np.float64).reshape(3) * MM_PER_M).tolist(),
            }
            for s in info["symmetries_continuous"]
        ]
    return out


def models_info_from_mm(info: dict) -> dict:
    """Inverse of ``models_info_to_mm``: symmetries_discrete become (4, 4) arrays, lengths metres."""
    out = {k: float(info[k]) / MM_PER_M for k in _INFO_LENGTHS}
    if "symmetries_discrete" in info:
        syms = []
        for flat in info["symmetries_discrete"]:
            T = np.asarray(flat, np.float64).reshape(4, 4).copy()
            T[:3, 3] /= MM_PER_M
            syms.append(T)
        out["symmetries_discrete"] = syms
    if "symmetries_continuous" in info:
        out["symmetries_continuous"] = [
            {
                "axis": np.asarray(s["axis"], np.float64).reshape(3),
                "offset": np.asarray(s["offset"], np.float64).reshape(3) / MM_PER_M,
            }
            for s in info["symmetries_continuous"]
        ]
    return out


def write_models(
    models_dir: str | os.PathLike,
    meshes: dict[int, trimesh.Trimesh],
    infos: dict[int, dict],
) -> None:
    """Writes obj_XXXXXX.ply (mm) and models_info.json (mm) for meshes given in metres.

    Textures are baked to vertex colours (BOP PLYs carry colour per vertex); vertices are kept as they are.

    Args:
        models_dir: the ``models`` folder (created).
        meshes: {obj_id: mesh in metres}.
        infos: {obj_id: models_info in metres, see ``models_info_to_mm`` (``ObjectModel.models_info``)}.
    """
    models_dir = Path(models_dir)
    if set(infos) != set(meshes):
        raise ValueError(f"models_info ids {sorted(infos)} differ from mesh ids {sorted(meshes)}")
    for obj_id, mesh in sorted(meshes.items()):
        mm = mesh.copy()
        if isinstance(mm.visual, trimesh.visual.TextureVisuals):
            mm.visual = mm.visual.to_color()
        mm.apply_scale(MM_PER_M)
        data = trimesh.exchange.ply.export_ply(mm, encoding="binary", vertex_normal=True)
        write_bytes_atomic(models_dir / BOP_PATHS["model"].format(obj_id=obj_id), data)
    write_json_atomic(
        models_dir / BOP_PATHS["models_info"],
        {int(k): models_info_to_mm(v) for k, v in sorted(infos.items())},
    )


def _load_json(path: Path) -> dict:
    if not path.is_file():
        raise BopFormatError(f"{path.name}: missing in {path.parent}")
    try:
        content = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BopFormatError(f"{path.name}: invalid JSON ({e.__class__.__name__}: {e}) in {path}") from e
    if not isinstance(content, dict):
        raise BopFormatError(f"{path.name}: top level must be an object keyed by id in {path}")
    return content


def _int_keys(content: dict, path: Path) -> dict[int, object]:
    try:
        return {int(k): v for k, v in content.items()}
    except ValueError as e:
        raise BopFormatError(f"{path.name}: keys must be integer ids ({e}) in {path}") from e


def _floats(entry: dict, key: str, n: int, where: str) -> list:
    v = entry.get(key) if isinstance(entry, dict) else None
    if v is None:
        raise BopFormatError(f"{where}: no {key}")
    a = np.asarray(v, np.float64) if isinstance(v, list) else np.zeros(0)
    if a.size != n or not np.all(np.isfinite(a)):
        raise BopFormatError(f"{where}: {key} must be {n} finite numbers")
    return a.tolist()


def read_image_bop(path: Path) -> np.ndarray:
    """``read_image`` with its errors as BopFormatError (one line naming the file)."""
    try:
        return read_image(path)
    except (FileNotFoundError, ValueError) as e:
        raise BopFormatError(str(e)) from e


class BopDataset:
    """Reads one split of a BOP dataset; per-scene JSONs are parsed once and cached.

    Args:
        root: dataset folder (holds ``models/`` and the split folders).
        split: e.g. "train_pbr", "test".
    """

    def __init__(self, root: str | os.PathLike, split: str = BOP_TRAIN_SPLIT):
        self.root = Path(root)
        self.split = split
        self._cache: dict[tuple[int, str], dict[int, object]] = {}
        self._models_info: dict[int, dict] | None = None

    def scene_ids(self) -> list[int]:
        """Sorted ids of the scene folders of the split."""
        split_dir = self.root / self.split
        if not split_dir.is_dir():
            raise BopFormatError(f"{self.split}: split folder missing in {self.root}")
        return sorted(int(p.name) for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())

    def _scene_file(self, scene_id: int, key: str) -> dict[int, object]:
        """Parsed scene_gt / scene_camera / scene_gt_info as {im_id: converted entry}, cached."""
        cached = self._cache.get((scene_id, key))
        if cached is not None:
            return cached
        path = scene_dir(self.root, self.split, scene_id) / BOP_PATHS[key]
        raw = _int_keys(_load_json(path), path)
        parse = {
            "scene_gt": self._parse_gt,
            "scene_camera": self._parse_camera,
            "scene_gt_info": self._parse_info,
        }
        out = {
            im_id: parse[key](entry, f"{path.name}: frame {im_id} in {path}") for im_id, entry in raw.items()
        }
        self._cache[(scene_id, key)] = out
        return out

    @staticmethod
    def _parse_gt(entry, where: str) -> list[GTPose]:
        if not isinstance(entry, list):
            raise BopFormatError(f"{where}: expected a list of instances")
        gts = []
        for gt_id, e in enumerate(entry):
            w = f"{where} instance {gt_id}"
            R, t = _floats(e, "cam_R_m2c", 9, w), _floats(e, "cam_t_m2c", 3, w)
            if not isinstance(e.get("obj_id"), int):
                raise BopFormatError(f"{w}: obj_id must be an integer")
            gts.append(GTPose(obj_id=e["obj_id"], T_cam_obj=_Rt_mm_to_T(R, t)))
        return gts

    @staticmethod
    def _parse_camera(entry, where: str) -> CameraInfo:
        K = np.asarray(_floats(entry, "cam_K", 9, where)).reshape(3, 3)
        scale = entry.get("depth_scale", 1.0)
        if not isinstance(scale, (int, float)) or not scale > 0:
            raise BopFormatError(f"{where}: depth_scale must be a positive number")
        T = None
        if "cam_R_w2c" in entry or "cam_t_w2c" in entry:
            T = _Rt_mm_to_T(_floats(entry, "cam_R_w2c", 9, where), _floats(entry, "cam_t_w2c", 3, where))
        return CameraInfo(K=K, depth_scale=float(scale), T_cam_world=T)

    @staticmethod
    def _parse_info(entry, where: str) -> list[GTInfo]:
        if not isinstance(entry, list):
            raise BopFormatError(f"{where}: expected a list of instances")
        try:
            return [
                GTInfo(
                    bbox_obj=[int(v) for v in e["bbox_obj"]],
                    bbox_visib=[int(v) for v in e["bbox_visib"]],
                    px_count_all=int(e["px_count_all"]),
                    px_count_valid=int(e["px_count_valid"]),
                    px_count_visib=int(e["px_count_visib"]),
                    visib_fract=float(e["visib_fract"]),
                )
                for e in entry
            ]
        except (KeyError, TypeError, ValueError) as e:
            raise BopFormatError(f"{where}: bad GT info entry ({e.__class__.__name__}: {e})") from e

    def _frame_entry(self, scene_id: int, im_id: int, key: str):
        entries = self._scene_file(scene_id, key)
        if im_id not in entries:
            path = scene_dir(self.root, self.split, scene_id) / BOP_PATHS[key]
            raise BopFormatError(f"{path.name}: frame {im_id} missing in {path}")
        return entries[im_id]

    def im_ids(self, scene_id: int) -> list[int]:
        """Sorted image ids of a scene (the keys of its scene_gt.json)."""
        return sorted(self._scene_file(scene_id, "scene_gt"))

    def camera(self, scene_id: int, im_id: int) -> CameraInfo:
        return self._frame_entry(scene_id, im_id, "scene_camera")

    def gt(self, scene_id: int, im_id: int) -> list[GTPose]:
        return self._frame_entry(scene_id, im_id, "scene_gt")

    def gt_info(self, scene_id: int, im_id: int) -> list[GTInfo]:
        return self._frame_entry(scene_id, im_id, "scene_gt_info")

    def rgb_path(self, scene_id: int, im_id: int) -> Path:
        """The rgb image of a frame, .jpg or .png, whichever exists."""
        sdir = scene_dir(self.root, self.split, scene_id)
        for ext in BOP_RGB_EXTS:
            p = sdir / BOP_PATHS["rgb"].format(im_id=im_id, ext=ext)
            if p.is_file():
                return p
        raise BopFormatError(f"rgb: no {im_id:06d}{'/'.join(BOP_RGB_EXTS)} image in {sdir / 'rgb'}")

    def read_frame(self, scene_id: int, im_id: int) -> BopFrame:
        """Loads one frame: rgb, depth (metres), camera, poses, masks and GT info."""
        sdir = scene_dir(self.root, self.split, scene_id)
        camera, gts = self.camera(scene_id, im_id), self.gt(scene_id, im_id)
        infos = self.gt_info(scene_id, im_id)
        if len(infos) != len(gts):
            raise BopFormatError(
                f"{BOP_PATHS['scene_gt_info']}: frame {im_id} has {len(infos)} entries, scene_gt.json has "
                f"{len(gts)} in {sdir}"
            )
        rgb_path = self.rgb_path(scene_id, im_id)
        rgb = read_image_bop(rgb_path)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise BopFormatError(f"{rgb_path.name}: expected an 8-bit RGB image, got {rgb.dtype} {rgb.shape}")
        hw = rgb.shape[:2]
        depth_path = sdir / BOP_PATHS["depth"].format(im_id=im_id)
        depth_raw = read_image_bop(depth_path)
        if depth_raw.shape != hw:
            raise BopFormatError(
                f"{depth_path.name}: shape {depth_raw.shape} differs from rgb {hw} in {sdir}"
            )
        depth = depth_raw.astype(np.float32) * np.float32(camera.depth_scale / MM_PER_M)

        masks = np.zeros((2, len(gts), *hw), bool)
        for k, key in enumerate(("mask", "mask_visib")):
            for gt_id in range(len(gts)):
                p = sdir / BOP_PATHS[key].format(im_id=im_id, gt_id=gt_id)
                m = read_image_bop(p)
                if m.shape[:2] != hw:
                    raise BopFormatError(f"{p.name}: shape {m.shape} differs from rgb {hw} in {p.parent}")
                masks[k, gt_id] = m > 0 if m.ndim == 2 else np.any(m > 0, axis=2)
        return BopFrame(
            scene_id=scene_id,
            im_id=im_id,
            rgb=rgb,
            depth=depth,
            camera=camera,
            gts=gts,
            masks=masks[0],
            masks_visib=masks[1],
            infos=infos,
        )

    def models_info(self) -> dict[int, dict]:
        """{obj_id: models_info in metres} (symmetries_discrete as (4, 4) arrays), cached."""
        if self._models_info is None:
            path = self.root / BOP_PATHS["models_dir"] / BOP_PATHS["models_info"]
            raw = _int_keys(_load_json(path), path)
            try:
                self._models_info = {k: models_info_from_mm(v) for k, v in raw.items()}
            except (KeyError, TypeError, ValueError) as e:
                raise BopFormatError(f"{path.name}: bad entry ({e.__class__.__name__}: {e}) in {path}") from e
        return self._models_info

    def model_path(self, obj_id: int) -> Path:
        """The PLY of an object (mm, as in BOP)."""
        p = self.root / BOP_PATHS["models_dir"] / BOP_PATHS["model"].format(obj_id=obj_id)
        if not p.is_file():
            raise BopFormatError(f"{p.name}: model missing in {p.parent}")
        return p
