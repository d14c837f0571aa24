"""The meshes one generator process renders and simulates: targets, distractors, occluders and floors.

The pool's geometry is built once per process (seeded), handed to the renderer once, and each scene picks
from it: re-creating GL meshes per scene would cost more than rendering the scene. What the textured
meshes look like is redrawn per scene (``scenes.sample_look``, uploaded with ``Renderer.set_texture``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import trimesh
from PIL import Image

from rgbtrack.data.objects import ObjectModel, mesh_diameter
from rgbtrack.data.synth.textures import procedural_texture


@dataclass
class PoolMesh:
    """One mesh of the pool.

    Attributes:
        kind: "target", "distractor", "occluder" or "floor".
        mesh: metres, centred (targets: the ``ObjectModel`` mesh).
        obj_id: BOP object id for targets (1-based), 0 otherwise.
        textured: whether it carries a texture (colour jitter then only tints it).
        hull: (V, 3) convex-hull vertices, the collision shape in physics.
        texture_size: side of the square texture image redrawn per scene (0: not redrawn).
    """

    kind: str
    mesh: trimesh.Trimesh
    obj_id: int
    textured: bool
    hull: np.ndarray
    texture_size: int = 0

    @functools.cached_property
    def diameter(self) -> float:
        return mesh_diameter(self.hull)


def _textured(mesh: trimesh.Trimesh, image: np.ndarray, uv: np.ndarray) -> trimesh.Trimesh:
    mesh.visual = trimesh.visual.TextureVisuals(
        uv=uv, material=trimesh.visual.material.SimpleMaterial(image=Image.fromarray(image))
    )
    return mesh


def _planar_uv(mesh: trimesh.Trimesh) -> np.ndarray:
    """Box-like projection UVs: good enough for random patterns on primitives."""
    v = mesh.vertices - mesh.bounds[0]
    ext = np.maximum(mesh.extents, 1e-9)
    axis = np.argmin(ext)
    keep = [a for a in range(3) if a != axis]
    return (v[:, keep] / ext[keep]) % 1.0


def _primitive(rng: np.random.Generator, size_range: tuple[float, float]) -> trimesh.Trimesh:
    s = rng.uniform(*size_range, 3)
    kind = rng.integers(4)
    if kind == 0:
        m = trimesh.creation.box(s)
    elif kind == 1:
        m = trimesh.creation.cylinder(radius=s[0] / 2, height=s[2], sections=24)
    elif kind == 2:
        m = trimesh.creation.icosphere(subdivisions=2, radius=s[0] / 2)
        m.apply_scale(s / s[0])
    else:
        m = trimesh.creation.capsule(radius=s[0] / 3, height=s[2], count=[12, 12])
    # unmerge so that per-face UVs do not share vertices across faces
    return trimesh.Trimesh(m.vertices[m.faces].reshape(-1, 3), np.arange(3 * len(m.faces)).reshape(-1, 3))


def _hull(mesh: trimesh.Trimesh) -> np.ndarray:
    return trimesh.convex.convex_hull(mesh.vertices).vertices


def build_pool(
    objects: list[ObjectModel],
    rng: np.random.Generator,
    n_distractors: int = 32,
    n_floors: int = 4,
    distractor_size: tuple[float, float] = (0.03, 0.15),
    floor_size: float = 4.0,
    texture_size: int = 128,
    floor_texture_size: int = 256,
) -> list[PoolMesh]:
    """Targets first (obj_id = position + 1), then distractors, one occluder board, and floors.

    Half the distractors are textured, the others get a colour per scene; the textures made here are
    placeholders of the right size, replaced per scene.
    """
    pool = [PoolMesh("target", o.mesh, i + 1, o.textured, _hull(o.mesh)) for i, o in enumerate(objects)]
    for j in range(n_distractors):
        m = _primitive(rng, distractor_size)
        textured = j % 2 == 0
        if textured:
            m = _textured(m, procedural_texture(rng, texture_size), _planar_uv(m))
        pool.append(PoolMesh("distractor", m, 0, textured, _hull(m), texture_size * textured))
    # a thin board that sequence mode slides in front of the target (sized per scene by placement depth)
    board = trimesh.creation.box((0.3, 0.3, 0.01))
    board = trimesh.Trimesh(board.vertices[board.faces].reshape(-1, 3), np.arange(36).reshape(-1, 3))
    board = _textured(board, procedural_texture(rng, texture_size), _planar_uv(board))
    pool.append(PoolMesh("occluder", board, 0, True, _hull(board), texture_size))
    for _ in range(n_floors):
        h = floor_size / 2
        quad = trimesh.Trimesh(
            vertices=[[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], faces=[[0, 1, 2], [0, 2, 3]], process=False
        )
        tiles = floor_size / rng.uniform(0.2, 1.0)  # texture repeats: a tile is 0.2..1 m
        uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) * min(tiles, 1.0)
        floor = _textured(quad, procedural_texture(rng, floor_texture_size), uv)
        pool.append(PoolMesh("floor", floor, 0, True, quad.vertices.copy(), floor_texture_size))
    return pool


def indices(pool: list[PoolMesh], kind: str) -> np.ndarray:
    """Positions in the pool of the meshes of one kind."""
    return np.array([i for i, p in enumerate(pool) if p.kind == kind], int)
