"""pyrender (EGL) behind the ``Renderer`` interface.

One ``OffscreenRenderer`` lives as long as this object: deleting it calls eglTerminate on the display that
MuJoCo shares, and a pyrender mesh binds to one live renderer. A camera class with our own projection
matrix makes any K, including a crop's, render exactly.
"""

from __future__ import annotations

import atexit

import numpy as np
import pyrender
import pyrender.renderer
import trimesh

import rgbtrack.render.egl  # noqa: F401  (sets PYOPENGL_PLATFORM before pyrender is imported)
from rgbtrack.geometry.se3 import make_T
from rgbtrack.render.base import MAX_LIGHTS, T_GL_CV, Renderer, gl_projection
from rgbtrack.render.types import SceneState

_storage_multisample = pyrender.renderer.glRenderbufferStorageMultisample
_OFFSCREEN = None


def _offscreen() -> pyrender.OffscreenRenderer:
    """One offscreen renderer per process, deleted only at exit (its delete() terminates the EGL display)."""
    global _OFFSCREEN
    if _OFFSCREEN is None:
        _OFFSCREEN = pyrender.OffscreenRenderer(640, 480)
        # Left to the garbage collector, PyOpenGL frees it during interpreter teardown and prints its handler
        # table to stdout, after an entry point's JSON line.
        atexit.register(_OFFSCREEN.delete)
    return _OFFSCREEN


def _single_sample(target, samples, fmt, width, height):
    """pyrender hard-codes 4x MSAA; one sample roughly doubles its speed on llvmpipe."""
    return _storage_multisample(target, 0, fmt, width, height)


class _KCamera(pyrender.Camera):
    """A pinhole camera whose projection comes from K (pyrender's IntrinsicsCamera shifts by 0.5 px)."""

    def __init__(self, near: float, far: float) -> None:
        super().__init__(znear=near, zfar=far)
        self.K = np.eye(3)

    def get_projection_matrix(self, width=None, height=None):
        return gl_projection(self.K, width, height, self.znear, self.zfar)


class _Scene(pyrender.Scene):
    """A scene whose directional-light shadow maps cover a fixed region in front of the camera.

    pyrender sizes them from the scene's bounds, recomputed over every mesh at each shadow pass (and
    broken on numpy 2); objects sit 0.3-1.5 m in front of the camera, the floor far wider."""

    centroid = np.array([0.0, 0.0, -0.8])  # OpenGL camera frame: 0.8 m in front
    scale = 1.6  # half-size of the region in metres (a 2048 px map: ~1.6 mm per texel)


def _aim(position_gl: np.ndarray, target_gl: np.ndarray) -> np.ndarray:
    """(4, 4) pose of a pyrender light at ``position_gl`` whose -z axis points at ``target_gl``."""
    z = position_gl - target_gl
    z = z / max(np.linalg.norm(z), 1e-9)
    x = np.cross([0.0, 1.0, 0.0], z)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    return make_T(np.stack([x, np.cross(z, x), z], axis=1), position_gl)


class PyrenderRenderer(Renderer):
    """Offscreen pyrender rendering: its own PBR (metallic-roughness) shading and lights.

    ``msaa=True`` smooths edges but costs ~2x and resolves depth from sub-pixel samples (up to ~2 mm off
    the pixel-centre depth on slanted faces), so it is off by default. ``shadows=True``: directional lights
    with ``cast_shadow`` cast shadows (pyrender has no point-light shadows).
    """

    def __init__(self, max_size: tuple[int, int] = (1280, 1024), msaa: bool = False, shadows: bool = False) -> None:
        super().__init__()
        self.max_size = tuple(int(s) for s in max_size)
        self.shadows = bool(shadows)
        pyrender.renderer.glRenderbufferStorageMultisample = _storage_multisample if msaa else _single_sample
        self._r = _offscreen()
        self._camera = _KCamera(self.near, self.far)
        self._scene = None

    def _load(self, meshes: list[trimesh.Trimesh]) -> None:
        scene = _Scene(bg_color=np.zeros(4), ambient_light=np.full(3, 0.3))
        self._nodes = []
        self._default_color = []
        for mesh in meshes:
            pm = pyrender.Mesh.from_trimesh(mesh, smooth=False)
            self._nodes.append(scene.add(pm))
            self._default_color.append([p.material.baseColorFactor.copy() for p in pm.primitives])
        scene.add(self._camera, pose=np.eye(4))
        # one point and one directional node per light slot; a slot's node is in the scene only while used
        self._point = [pyrender.Node(light=pyrender.PointLight(color=np.ones(3))) for _ in range(MAX_LIGHTS)]
        self._directional = [pyrender.Node(light=pyrender.DirectionalLight(color=np.ones(3)))
                             for _ in range(MAX_LIGHTS)]
        self._scene = scene

    def _draw(self, state: SceneState, only: int | None, rgb: bool) -> tuple[np.ndarray | None, np.ndarray]:
        W, H = state.width, state.height
        if W > self.max_size[0] or H > self.max_size[1]:
            raise ValueError(f"image {W}x{H} is larger than the renderer's max_size {self.max_size}")
        if (self._r.viewport_width, self._r.viewport_height) != (W, H):
            self._r.viewport_width, self._r.viewport_height = W, H
        self._camera.K = state.K
        for i, node in enumerate(self._nodes):
            node.mesh.is_visible = bool(state.visible[i]) if only is None else i == only
            if node.mesh.is_visible:
                self._scene.set_pose(node, T_GL_CV @ state.T_cam_mesh[i])
                for p, default in zip(node.mesh.primitives, self._default_color[i], strict=True):
                    p.material.baseColorFactor = default if state.rgba is None else state.rgba[i]
                    if state.materials is not None:
                        _, shininess, metallic = state.materials[i]
                        p.material.metallicFactor, p.material.roughnessFactor = metallic, 1.0 - shininess
        self._scene.ambient_light = np.asarray(state.ambient, float)
        shadows = False
        for j in range(MAX_LIGHTS):
            light = state.lights[j] if j < len(state.lights) else None
            for kind, node in ((False, self._point[j]), (True, self._directional[j])):
                on = light is not None and light.directional == kind
                if on != self._scene.has_node(node):
                    (self._scene.add_node if on else self._scene.remove_node)(node)
                if on:
                    # pyrender point lights fall off with 1/d^2: intensity 1 so ``color`` is the value at 1 m
                    node.light.color = np.asarray(light.color, float)
                    node.light.intensity = 1.0
                    self._scene.set_pose(node, _aim(T_GL_CV[:3, :3] @ light.position,
                                                    T_GL_CV[:3, :3] @ light.target))
                    shadows |= kind and light.cast_shadow
        flags = pyrender.RenderFlags.NONE if rgb else pyrender.RenderFlags.DEPTH_ONLY
        if rgb and shadows and self.shadows:
            flags |= pyrender.RenderFlags.SHADOWS_DIRECTIONAL
        out = self._r.render(self._scene, flags=flags)
        color, depth = (out if rgb else (None, out))
        # pyrender hands out views of its read buffer (read-only); callers composite backgrounds in place
        return (None if color is None else np.array(color)), depth.astype(np.float32)

    def _set_texture(self, mesh_id: int, image: np.ndarray) -> None:
        textures = [p.material.baseColorTexture for p in self._nodes[mesh_id].mesh.primitives]
        if not textures or any(t is None for t in textures):
            raise ValueError(f"set_texture: mesh {mesh_id} has no texture")
        self._r._platform.make_current()
        for tex in textures:
            uploaded = tex._in_context()  # else pyrender uploads it at its first draw
            if uploaded:
                tex._remove_from_context()
            tex.source = np.ascontiguousarray(image[..., :3])
            if uploaded:
                tex._add_to_context()
