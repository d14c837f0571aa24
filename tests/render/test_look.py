"""Per-scene looks on both backends: texture swaps without reloading, shadows, directional lights, materials."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from rgbtrack.geometry.se3 import make_T
from rgbtrack.render import Light, SceneState, make_renderer


def _scene():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    box = trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3), np.arange(36).reshape(-1, 3))
    box.visual = trimesh.visual.TextureVisuals(
        uv=(box.vertices[:, :2] + 0.05) / 0.1,
        material=trimesh.visual.material.SimpleMaterial(image=Image.fromarray(img)))
    wall = trimesh.Trimesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    T_box = make_T(Rotation.from_euler("xyz", [30, 40, 0], degrees=True).as_matrix(), [0, 0, 0.6])
    T_wall = make_T(Rotation.from_euler("x", 180, degrees=True).as_matrix(), [0, 0, 0.75])
    return img, [box, wall], np.stack([T_box, T_wall])


def _state(poses, **kw):
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    light = Light(np.array([0.4, -0.5, 0.0]), np.full(3, 0.9), directional=kw.pop("directional", True),
                  cast_shadow=kw.pop("shadow", False),
                  target=np.array([0.0, 0.0, 0.7]))
    return SceneState(poses, np.array([True, True]), K, 320, 240, lights=[light], ambient=np.full(3, 0.2), **kw)


@pytest.mark.parametrize("backend", ["mujoco", "pyrender"])
def test_texture_swap_shadows_and_materials(backend):
    img, meshes, poses = _scene()
    r = make_renderer(backend, shadows=True)
    r.set_meshes(meshes)
    r.set_texture(0, img)  # before the first draw too (pyrender uploads textures at its first draw)
    base = r.render(_state(poses)).rgb[0].astype(int)
    r.set_texture(0, img)  # the same image again: the same frame
    assert np.abs(r.render(_state(poses)).rgb[0] - base).max() == 0
    r.set_texture(0, 255 - img)
    swapped = r.render(_state(poses))
    box_only = (swapped.depth[0] > 0) & (swapped.depth[0] < 0.7)
    assert box_only.sum() > 1000
    assert np.abs(swapped.rgb[0] - base)[box_only].mean() > 8  # the box changed ...
    assert np.abs(swapped.rgb[0] - base)[~box_only & (swapped.depth[0] > 0)].max() <= 2  # ... the wall did not
    r.set_texture(0, img)
    # the box's shadow darkens part of the wall behind it
    shadowed = r.render(_state(poses, shadow=True)).rgb[0].astype(int)
    wall = ~box_only & (swapped.depth[0] > 0)
    darker = (base - shadowed).sum(-1)[wall]
    assert (darker > 30).mean() > 0.02
    # materials: a specular, metallic box under a point light differs from a matte one
    matte, shiny = np.zeros((2, 3)), np.array([[1.0, 0.1, 0.9], [0.0, 0.0, 0.0]])
    a = r.render(_state(poses, materials=matte, directional=False)).rgb[0].astype(int)
    b = r.render(_state(poses, materials=shiny, directional=False)).rgb[0].astype(int)
    assert np.abs(a - b)[box_only].mean() > 0.5  # was 0.0005 when the backend ignored them
    with pytest.raises(ValueError, match="has no texture"):
        r.set_texture(1, img)
