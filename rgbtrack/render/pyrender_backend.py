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


class PyrenderRenderer(Renderer):
    """Offscreen pyrender rendering.

    ``msaa=True`` smooths edges but costs ~2x and resolves depth from sub-pixel samples (up to ~2 mm off
    the pixel-centre depth on slanted faces), so it is off by default.
    """

    def __init__(self, max_size: tuple[int, int] = (1280, 1024), msaa: bool = False) -> None:
        super().__init__()
        self.max_size = tuple(int(s) for s in max_size)
        pyrender.renderer.glRenderbufferStorageMultisample = _storage_multisample if msaa else _single_sample
        self._r = _offscreen()
        self._camera = _KCamera(self.near, self.far)
        self._scene = None

    def _load(self, meshes: list[trimesh.Trimesh]) -> None:
        scene = pyrender.Scene(bg_color=np.zeros(4), ambient_light=np.full(3, 0.3))
        self._nodes = []
        self._default_color = []
        for mesh in meshes:
            pm = pyrender.Mesh.from_trimesh(mesh, smooth=False)
            self._nodes.append(scene.add(pm))
            self._default_color.append([p.material.baseColorFactor.copy() for p in pm.primitives])
        scene.add(self._camera, pose=np.eye(4))
        self._lights = [scene.add(pyrender.PointLight(color=np.ones(3), intensity=0.0)) for _ in range(MAX_LIGHTS)]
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
        self._scene.ambient_light = np.asarray(state.ambient, float)
        for j, node in enumerate(self._lights):
            on = j < len(state.lights)
            # pyrender point lights fall off with 1/d^2: scale so ``color`` means the intensity at 1 m
            node.light.intensity = 1.0 if on else 0.0
            if on:
                light = state.lights[j]
                node.light.color = np.asarray(light.color, float)
                self._scene.set_pose(node, make_T(np.eye(3), T_GL_CV[:3, :3] @ light.position))
        flags = pyrender.RenderFlags.NONE if rgb else pyrender.RenderFlags.DEPTH_ONLY
        out = self._r.render(self._scene, flags=flags)
        color, depth = (out if rgb else (None, out))
        # pyrender hands out views of its read buffer (read-only); callers composite backgrounds in place
        return (None if color is None else np.array(color)), depth.astype(np.float32)
