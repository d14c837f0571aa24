"""Rendering: one interface (``Renderer``), two backends (MuJoCo's renderer and pyrender), both on EGL."""

import rgbtrack.render.egl  # noqa: F401  (must run before pyrender or mujoco are imported)
from rgbtrack.errors import ConfigError
from rgbtrack.render.base import Renderer, default_lights, gl_frustum, gl_projection
from rgbtrack.render.types import Light, RenderOutput, SceneState

BACKENDS = ("mujoco", "pyrender")


def check_backend(backend: str) -> str:
    """``backend`` if it names a renderer, else ConfigError (checked before long work starts)."""
    if backend not in BACKENDS:
        raise ConfigError(f"renderer: unknown backend {backend!r} (use renderer={' or renderer='.join(BACKENDS)})")
    return backend


def make_renderer(backend: str = "mujoco", **kwargs) -> Renderer:
    """Build a renderer by backend name; kwargs go to its constructor."""
    check_backend(backend)
    if backend == "mujoco":
        from rgbtrack.render.mujoco_backend import MujocoRenderer

        return MujocoRenderer(**kwargs)
    if backend == "pyrender":
        from rgbtrack.render.pyrender_backend import PyrenderRenderer

        return PyrenderRenderer(**kwargs)
    raise AssertionError(backend)  # check_backend lists every backend


def renderer_from_config(node) -> Renderer:
    """The renderer a config's ``renderer`` group chooses (``backend`` and its constructor's ``args``)."""
    from omegaconf import OmegaConf

    plain = OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else dict(node)
    return make_renderer(str(plain["backend"]), **(plain.get("args") or {}))


__all__ = [
    "BACKENDS", "Light", "check_backend", "renderer_from_config", "RenderOutput", "Renderer", "SceneState",
    "default_lights", "gl_frustum",
    "gl_projection", "make_renderer",
]
