"""Rendering: one interface (``Renderer``), two backends (MuJoCo's renderer and pyrender), both on EGL."""

import rgbtrack.render.egl  # noqa: F401  (must run before pyrender or mujoco are imported)
from rgbtrack.errors import ConfigError
from rgbtrack.render.base import Renderer, default_lights, gl_frustum, gl_projection
from rgbtrack.render.types import Light, RenderOutput, SceneState

BACKENDS = ("mujoco", "pyrender")


def make_renderer(backend: str = "mujoco", **kwargs) -> Renderer:
    """Build a renderer by backend name; kwargs go to its constructor."""
    if backend == "mujoco":
        from rgbtrack.render.mujoco_backend import MujocoRenderer

        return MujocoRenderer(**kwargs)
    if backend == "pyrender":
        from rgbtrack.render.pyrender_backend import PyrenderRenderer

        return PyrenderRenderer(**kwargs)
    raise ConfigError(f"renderer: unknown backend {backend!r} (use renderer={' or renderer='.join(BACKENDS)})")


__all__ = [
    "BACKENDS", "Light", "RenderOutput", "Renderer", "SceneState", "default_lights", "gl_frustum",
    "gl_projection", "make_renderer",
]
