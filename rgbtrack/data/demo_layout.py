"""The FoundationPose demo / YCBInEOAT sequence layout, used for tracking.

::

    SEQ/rgb/000000.png                 colour frames (real sequences name them by timestamp)
    SEQ/depth/000000.png               uint16 millimetres, optional
    SEQ/masks/000000.png               0/255 object mask, at least for the first frame
    SEQ/cam_K.txt                      3x3 intrinsics, one row per line
    SEQ/mesh/<name>.obj (+ .mtl, texture)   metres
    SEQ/annotated_poses/000000.txt     4x4 T_cam_obj, metres, one row per line

Paths come from ``rgbtrack.data.layouts.DEMO_PATHS``. Frames are matched by file stem, so sequences
written here (``{i:06d}``) and the original timestamp-named ones read the same way, and a frame's stem
is its id all the way to the tracker's outputs.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from rgbtrack.data.io import as_rgb8, read_image, write_bytes_atomic, write_image_atomic
from rgbtrack.data.layouts import DEMO_PATHS, MM_PER_M, frame_stem, image_files, read_cam_K, read_pose, write_pose


def write_demo_frame(
    seq_dir: str | os.PathLike,
    i: int,
    rgb: np.ndarray,
    depth_m: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    T_cam_obj: np.ndarray | None = None,
) -> None:
    """Writes frame ``i`` of a sequence: rgb and, when given, depth, mask and GT pose.

    Args:
        seq_dir: the sequence folder.
        i: frame index (file stem ``{i:06d}``).
        rgb: (H, W, 3) uint8.
        depth_m: (H, W) metres, 0 = no depth; stored as uint16 mm.
        mask: (H, W) bool; stored as 0/255.
        T_cam_obj: (4, 4) metres.
    """
    seq_dir = Path(seq_dir)
    stem = frame_stem(i)
    write_image_atomic(seq_dir / DEMO_PATHS["rgb_dir"] / f"{stem}.png", rgb)
    if depth_m is not None:
        path = seq_dir / DEMO_PATHS["depth"].format(stem=stem)
        d = np.asarray(depth_m, np.float64)
        if not np.all(np.isfinite(d)) or np.any(d < 0):
            raise ValueError(f"{path.name}: depth must be finite and >= 0 metres")
        mm = np.rint(d * MM_PER_M)
        if mm.size and mm.max() > np.iinfo(np.uint16).max:
            raise ValueError(f"{path.name}: depth {d.max():.3f} m overflows uint16 millimetres")
        write_image_atomic(path, mm.astype(np.uint16))
    if mask is not None:
        write_image_atomic(seq_dir / DEMO_PATHS["mask"].format(stem=stem), np.asarray(mask, bool))
    if T_cam_obj is not None:
        write_pose(seq_dir / DEMO_PATHS["pose"].format(stem=stem), T_cam_obj)


def write_textured_obj(out_dir: str | os.PathLike, mesh: trimesh.Trimesh, name: str) -> Path:
    """Exports a mesh as ``out_dir/<name>.obj`` + ``<name>.mtl`` + ``<name>.png`` (texture), units unchanged.

    trimesh names the texture after the material and the mtl ``material.mtl`` unless told otherwise, so both
    are named explicitly; the texture is re-encoded as PNG. Untextured meshes get only the .obj (vertex
    colours inline).

    Returns:
        The .obj path.
    Raises:
        ValueError: a texture referenced by the .mtl was not written.
    """
    out_dir = Path(out_dir)
    mesh = mesh.copy()
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        material = visual.material.to_simple() if hasattr(visual.material, "to_simple") else visual.material
        material = material.copy()
        material.name = name
        if material.image is not None:
            # a copied PIL image has no .format, which makes trimesh write "<name>.png"
            material.image = material.image.copy()
        mesh.visual = trimesh.visual.TextureVisuals(uv=visual.uv, material=material)
    text, files = trimesh.exchange.obj.export_obj(
        mesh, include_texture=True, return_texture=True, mtl_name=f"{name}.mtl", header=None
    )
    for fname, data in files.items():
        write_bytes_atomic(out_dir / fname, data)
    for line in files.get(f"{name}.mtl", b"").decode().splitlines():
        if line.startswith("map_Kd") and not (out_dir / line.split(maxsplit=1)[1].strip()).is_file():
            raise ValueError(f"{name}.mtl: texture {line.split()[1]} was not written to {out_dir}")
    obj_path = out_dir / f"{name}.obj"
    write_bytes_atomic(obj_path, text.encode())
    return obj_path


def write_demo_mesh(seq_dir: str | os.PathLike, mesh: trimesh.Trimesh, name: str) -> Path:
    """Exports the object mesh (metres) with its texture into ``SEQ/mesh/``; returns the .obj path."""
    return write_textured_obj(Path(seq_dir) / DEMO_PATHS["mesh_dir"], mesh, name)


class DemoSequence:
    """Reads a demo / YCBInEOAT sequence.

    Attributes:
        seq_dir: the sequence folder.
        K: (3, 3) intrinsics from cam_K.txt (or the ``cam_K`` file given).
        rgb_paths: the frames, sorted by file name.
        stems: the frames' file stems, their ids in every output.
    Raises:
        FileNotFoundError: rgb/ or cam_K.txt missing, or rgb/ has no image (message names the path).
        ValueError: cam_K.txt is malformed.
    """

    def __init__(self, seq_dir: str | os.PathLike, cam_K: str | os.PathLike | None = None):
        self.seq_dir = Path(seq_dir)
        rgb_dir = self.seq_dir / DEMO_PATHS["rgb_dir"]
        if not rgb_dir.is_dir():
            raise FileNotFoundError(f"{rgb_dir}: rgb folder missing")
        self.rgb_paths = image_files(rgb_dir)
        if not self.rgb_paths:
            raise FileNotFoundError(f"{rgb_dir}: no image frames")
        self.K = read_cam_K(cam_K or self.seq_dir / DEMO_PATHS["cam_K"])  # cam_K: another file instead

    def __len__(self) -> int:
        return len(self.rgb_paths)

    @property
    def stems(self) -> list[str]:
        return [p.stem for p in self.rgb_paths]

    def _optional(self, key: str, i: int) -> Path | None:
        p = self.seq_dir / DEMO_PATHS[key].format(stem=self.rgb_paths[i].stem)
        return p if p.is_file() else None

    def rgb(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of frame i."""
        return as_rgb8(read_image(self.rgb_paths[i]), str(self.rgb_paths[i]))

    def depth(self, i: int) -> np.ndarray | None:
        """(H, W) float32 metres of frame i (0 = no depth), or None without a depth file."""
        p = self._optional("depth", i)
        if p is None:
            return None
        d = read_image(p)
        if d.ndim != 2:
            raise ValueError(f"{p.name}: depth must be single-channel, got shape {d.shape} in {p.parent}")
        return d.astype(np.float32) / np.float32(MM_PER_M)

    def mask(self, i: int) -> np.ndarray | None:
        """(H, W) bool mask of frame i, or None without a mask file (colour masks: any channel > 0)."""
        p = self._optional("mask", i)
        if p is None:
            return None
        m = read_image(p)
        return m > 0 if m.ndim == 2 else np.any(m > 0, axis=2)

    def gt_pose(self, i: int) -> np.ndarray | None:
        """(4, 4) T_cam_obj in metres of frame i, or None without an annotated pose."""
        p = self._optional("pose", i)
        return None if p is None else read_pose(p)

    @property
    def mesh_path(self) -> Path | None:
        """The single .obj in mesh/, None when there is none; ValueError when there are several."""
        mesh_dir = self.seq_dir / DEMO_PATHS["mesh_dir"]
        objs = sorted(mesh_dir.glob("*.obj")) if mesh_dir.is_dir() else []
        if len(objs) > 1:
            raise ValueError(f"mesh: {len(objs)} .obj files, expected one, in {mesh_dir}")
        return objs[0] if objs else None
