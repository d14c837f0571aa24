"""The object model, made in one place for train, infer and eval: mesh, units, recentring, diameter,
symmetries, and for a BOP dataset the obj_id -> mesh index map.

A user's mesh comes in its own frame and units. Inside rgbtrack a mesh is always in metres and recentred on
its bounding-box centre (renderers and crops assume the object centre is the origin); ``ObjectModel``
keeps the offset so poses can be reported in the user's own mesh frame again:

    p_user = p_centred + offset        T_cam_user = T_cam_centred @ T_centred_user

For a BOP dataset the "user frame" is the frame of its models (``models/obj_*.ply``), in which its ground
truth poses and symmetries are given; ``load_dataset_objects`` makes every object in that frame, whether
it renders the dataset's PLY or the original textured mesh gen_data made it from.
"""

from __future__ import annotations

import hashlib
import logging
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.distance import pdist

from rgbtrack.data.bop import BopDataset
from rgbtrack.data.layouts import read_gen_manifest
from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.se3 import inv_T, make_T
from rgbtrack.geometry.symmetry import symmetry_transforms

log = logging.getLogger(__name__)

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
# Objects that rgbtrack is meant for (hand-held to furniture size), as a bounding-box diagonal in metres.
PLAUSIBLE_DIAG_M = (0.005, 3.0)
TYPICAL_DIAG_M = 0.2
# Model points of every point-based pose error (ADD, ADD-S, MSSD, MSPD): an area-uniform surface sample,
# not the vertices (a low-poly CAD box has 8), with a fixed seed so eval, validation and BOP agree.
MODEL_POINTS = 3000
MODEL_POINTS_SEED = 0


class MeshError(RgbtrackError):
    """A mesh file that cannot be used; the message names the file and the problem."""


@dataclass
class ObjectModel:
    """A mesh ready for rendering: metres, centred on its bounding box.

    Attributes:
        name: short identifier (file stem unless given).
        path: the user's file.
        mesh: the centred mesh in metres, with its texture or vertex colours.
        offset: (3,) position of the bbox centre in the user's frame, metres.
        units: the units the file was read in ("m", "cm" or "mm").
        diameter: largest distance between two vertices, metres.
        symmetries: (S, 4, 4) transforms of the centred frame that leave the object's look unchanged
            (metres, identity first; S = 1 for an object without symmetries).
    """

    name: str
    path: Path
    mesh: trimesh.Trimesh
    offset: np.ndarray
    units: str
    diameter: float
    symmetries: np.ndarray = field(default_factory=lambda: np.eye(4)[None])
    _samples: dict[int, np.ndarray] = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def radius(self) -> float:
        return self.diameter / 2.0

    @property
    def T_centred_user(self) -> np.ndarray:
        """(4, 4) maps points of the user's mesh frame (in metres) to the centred frame."""
        return make_T(np.eye(3), -self.offset)

    @property
    def T_user_centred(self) -> np.ndarray:
        """(4, 4) maps points of the centred frame to the user's mesh frame."""
        return inv_T(self.T_centred_user)

    def to_centred(self, T_cam_user: np.ndarray) -> np.ndarray:
        """Poses (..., 4, 4) of the user's mesh frame -> poses of the centred mesh (what renderers draw)."""
        return np.asarray(T_cam_user, np.float64) @ self.T_user_centred

    def to_user(self, T_cam_centred: np.ndarray) -> np.ndarray:
        """Poses (..., 4, 4) of the centred mesh -> poses of the user's mesh frame."""
        return np.asarray(T_cam_centred, np.float64) @ self.T_centred_user

    @property
    def symmetries_user(self) -> np.ndarray:
        """(S, 4, 4) the symmetries in the user's mesh frame (where its ground-truth poses live)."""
        return self.T_user_centred @ self.symmetries @ self.T_centred_user

    def model_points(self, n: int = MODEL_POINTS) -> np.ndarray:
        """(n, 3) float64 model points of the pose errors in the centred frame, metres: ``surface_sample``
        of the mesh, computed once per n (read-only; the same points in every call and process)."""
        if n not in self._samples:
            self._samples[n] = surface_sample(self.mesh, n)
        return self._samples[n]

    def model_points_user(self, n: int = MODEL_POINTS) -> np.ndarray:
        """(n, 3) float64 ``model_points`` in the user's mesh frame (where its poses live), metres."""
        return self.model_points(n) + self.offset

    @property
    def textured(self) -> bool:
        return isinstance(self.mesh.visual, trimesh.visual.TextureVisuals)

    def models_info(self) -> dict:
        """BOP ``models_info`` fields of the centred mesh, in metres (the BOP writer converts to mm)."""
        return {**models_info_from_mesh(self.mesh), "diameter": self.diameter}


def models_info_from_mesh(mesh: trimesh.Trimesh) -> dict:
    """models_info fields of a mesh in metres: diameter (max vertex distance), min_x/y/z, size_x/y/z."""
    lo, hi = np.asarray(mesh.bounds, np.float64)
    size = hi - lo
    info = {"diameter": mesh_diameter(mesh.vertices)}
    for i, axis in enumerate("xyz"):
        info[f"min_{axis}"] = float(lo[i])
        info[f"size_{axis}"] = float(size[i])
    return info


def surface_sample(mesh: trimesh.Trimesh, n: int = MODEL_POINTS, seed: int = MODEL_POINTS_SEED) -> np.ndarray:
    """(n, 3) float64 points drawn uniformly by area on the mesh's surface, in the mesh's frame and units;
    deterministic: the same mesh and seed give the same points. A mesh without area (all faces degenerate)
    gives its (V, 3) vertices instead."""
    if not mesh.area > 0:
        pts = np.asarray(mesh.vertices, np.float64)
    else:
        pts = np.asarray(trimesh.sample.sample_surface(mesh, n, seed=seed)[0], np.float64)
    pts.setflags(write=False)
    return pts


def symmetries_from_info(info: Mapping, max_step_rad: float = np.pi / 36) -> np.ndarray:
    """(S, 4, 4) symmetry transforms of one object's models_info **in metres** (``BopDataset.models_info``:
    symmetries_discrete as (4, 4) arrays, symmetries_continuous as {axis, offset} in metres); continuous
    symmetries are discretised in steps of at most ``max_step_rad`` (5 deg, as FoundationPose)."""
    return symmetry_transforms(list(info.get("symmetries_discrete", [])), list(info.get("symmetries_continuous", [])),
                               max_step_rad)


def with_symmetries(obj: ObjectModel, symmetries_user: np.ndarray) -> ObjectModel:
    """``obj`` with symmetries given in its user frame (S, 4, 4), stored in the centred frame."""
    S = np.asarray(symmetries_user, np.float64).reshape(-1, 4, 4)
    return replace(obj, symmetries=obj.T_centred_user @ S @ obj.T_user_centred)


def mesh_diameter(vertices: np.ndarray) -> float:
    """Largest distance between two of the (N, 3) vertices, via their convex hull (fast for big meshes)."""
    pts = np.asarray(vertices, np.float64)
    if len(pts) > 64:
        try:
            pts = trimesh.convex.convex_hull(pts).vertices
        except Exception:  # degenerate (flat) point sets have no 3D hull: fall back to all points
            pts = pts[np.unique(pts.round(9), axis=0, return_index=True)[1]]
    return float(pdist(pts).max()) if len(pts) > 1 else 0.0


def guess_units(extents: np.ndarray) -> str:
    """The unit that makes a bounding box of these (3,) raw extents closest to a typical object size.

    Closeness is measured in log scale to TYPICAL_DIAG_M, so a 123-unit box reads as 12 cm (mm), not 1.2 m.
    """
    diag = max(float(np.linalg.norm(extents)), 1e-12)
    return min(UNIT_SCALE, key=lambda u: abs(np.log(diag * UNIT_SCALE[u] / TYPICAL_DIAG_M)))


# File signatures of images that end up named like meshes (a texture renamed, a wrong download).
_IMAGE_MAGIC = {b"\x89PNG": "a PNG image", b"\xff\xd8\xff": "a JPEG image", b"GIF8": "a GIF image",
                b"BM": "a BMP image"}


def _load_trimesh(path: Path) -> trimesh.Trimesh:
    if not path.exists():
        raise MeshError(f"{path}: mesh file not found")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path}: unsupported mesh format {path.suffix!r} (use one of {', '.join(MESH_SUFFIXES)})")
    with open(path, "rb") as f:
        head = f.read(8)
    for magic, what in _IMAGE_MAGIC.items():
        if head.startswith(magic):
            raise MeshError(f"{path}: not a mesh, the file is {what}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for corrupt files; report one line
        raise MeshError(f"{path}: cannot read mesh ({type(e).__name__}: {str(e).splitlines()[0][:120]})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0 or len(loaded.vertices) < 3:
        raise MeshError(f"{path}: not a mesh, or a mesh with no faces (is it really a {path.suffix} file?)")
    if not np.isfinite(loaded.vertices).all():
        raise MeshError(f"{path}: mesh has non-finite vertex coordinates")
    return loaded


def _check_texture(path: Path, mesh: trimesh.Trimesh) -> None:
    """A material that names a texture image which did not load means the mesh would render untextured."""
    if not path.suffix.lower() == ".obj":
        return
    mtl_names = []
    for line in path.read_text(errors="ignore").splitlines():
        if line.startswith("mtllib"):
            mtl_names.append(line.split(maxsplit=1)[1].strip())
    for name in mtl_names:
        mtl = path.parent / name
        if not mtl.exists():
            raise MeshError(f"{path}: material file {name} not found")
        for line in mtl.read_text(errors="ignore").splitlines():
            parts = line.strip().split()
            if parts and parts[0] == "map_Kd":
                tex = path.parent / parts[-1]
                if not tex.exists():
                    raise MeshError(f"{path}: texture image {parts[-1]} (from {name}) not found")
                image = getattr(getattr(mesh.visual, "material", None), "image", None)
                if image is None:
                    raise MeshError(f"{path}: texture image {parts[-1]} could not be loaded")


def load_object(
    path: str | Path,
    units: str = "auto",
    name: str | None = None,
    scale: float = 1.0,
) -> ObjectModel:
    """Load a mesh file as an ``ObjectModel`` in metres, centred on its bounding box.

    Args:
        path: OBJ/PLY/GLB/GLTF/STL/OFF file; OBJ textures are read from its MTL.
        units: "m", "cm", "mm", or "auto" (guess from the size and warn when the guess is not metres).
        name: identifier; defaults to the file stem.
        scale: extra factor on top of the units (e.g. a CAD model of unknown scale).

    Raises:
        MeshError: missing, unreadable, empty, texture missing, or a size that the units make implausible.
    """
    path = Path(path)
    if units not in ("auto", *UNIT_SCALE):
        raise MeshError(f"{path}: unknown units {units!r} (use m, cm, mm or auto)")
    mesh = _load_trimesh(path)
    _check_texture(path, mesh)
    raw_extents = mesh.extents
    if units == "auto":
        units = guess_units(raw_extents)
        if units != "m":
            log.warning("%s: extents %s look like %s; reading it as %s (pass units= to be explicit)",
                        path, np.round(raw_extents, 3).tolist(), units, units)
    factor = UNIT_SCALE[units] * scale
    diag_m = float(np.linalg.norm(raw_extents)) * factor
    if not PLAUSIBLE_DIAG_M[0] <= diag_m <= PLAUSIBLE_DIAG_M[1] and scale == 1.0:
        likely = guess_units(raw_extents)
        raise MeshError(
            f"{path}: declared units {units!r} give a {diag_m:.3g} m object; "
            f"its extents look like {likely!r} (set units={likely})"
        )
    mesh = mesh.copy()
    mesh.apply_scale(factor)
    offset = mesh.bounds.mean(axis=0)
    mesh.apply_translation(-offset)
    return ObjectModel(
        name=name or path.stem,
        path=path,
        mesh=mesh,
        offset=offset,
        units=units,
        diameter=mesh_diameter(mesh.vertices),
    )


class ObjectSet(Mapping):
    """The objects of a BOP dataset: {obj_id: ObjectModel} in the frame of the dataset's models, and the one
    obj_id -> mesh index map of every renderer that holds them (``meshes`` in that order)."""

    def __init__(self, objects: Mapping[int, ObjectModel]):
        self._objects = {int(k): objects[k] for k in sorted(objects)}
        self._index = {obj_id: i for i, obj_id in enumerate(self._objects)}

    def __getitem__(self, obj_id: int) -> ObjectModel:
        return self._objects[obj_id]

    def __iter__(self) -> Iterator[int]:
        return iter(self._objects)

    def __len__(self) -> int:
        return len(self._objects)

    def index(self, obj_id: int) -> int:
        """The renderer's mesh index of ``obj_id``."""
        if obj_id not in self._index:
            raise RgbtrackError(f"object {obj_id} is not in the dataset (have {sorted(self._index)})")
        return self._index[obj_id]

    @property
    def meshes(self) -> list[trimesh.Trimesh]:
        """The centred meshes in mesh-index order (``Renderer.set_meshes``)."""
        return [o.mesh for o in self._objects.values()]

    def fingerprint(self) -> str:
        """A hash of what a renderer draws of these objects (ids, geometry, texture or vertex colours), so that
        crops rendered from the textured originals and from the BOP models' vertex colours never mix."""
        h = hashlib.sha256()
        for obj_id, o in self._objects.items():
            v = o.mesh.visual
            image = getattr(getattr(v, "material", None), "image", None) if v.kind == "texture" else None
            parts = [np.int64(obj_id), o.mesh.vertices, o.mesh.faces,
                     np.asarray(image) if image is not None else np.zeros(0),
                     v.vertex_colors if v.kind == "vertex" else np.zeros(0)]
            for a in parts:
                h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()[:16]


def load_dataset_objects(data_dir: str | Path, split: str | None = None) -> ObjectSet:
    """The objects of a BOP dataset folder, each in the frame of its BOP model, with its symmetries.

    Renders the original textured meshes named in a gen_data manifest where they still exist (gen_data's
    BOP models are those meshes recentred, so the model frame is their centred frame), else the dataset's
    PLY (vertex colours, mm; any placement: recentred here, with the offset kept).
    """
    data_dir = Path(data_dir)
    ds = BopDataset(data_dir) if split is None else BopDataset(data_dir, split)
    infos = ds.models_info()
    fp = read_gen_manifest(data_dir)
    originals = {}
    if fp is not None:
        originals = {i + 1: Path(p) for i, p in enumerate(fp.get("objects", []))}
        units = fp.get("units", "auto")
    objects = {}
    for obj_id, info in sorted(infos.items()):
        path = originals.get(obj_id)
        if path is not None and path.is_file():
            obj = load_object(path, units=units)
            obj = replace(obj, offset=np.zeros(3))  # gen_data wrote this mesh centred: model frame = centred
        else:
            if path is not None:
                warnings.warn(f"{path}: original mesh not found, rendering the BOP model (vertex colours)",
                              stacklevel=2)
            obj = load_object(ds.model_path(obj_id), units="mm")
        objects[obj_id] = with_symmetries(obj, symmetries_from_info(info))
    return ObjectSet(objects)
