"""What goes into a renderer and what comes out, independent of the backend."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Columns of ``SceneState.materials``: each backend maps them to its own shading model (MuJoCo's
# specular / shininess, pyrender's metallic-roughness PBR with roughness = 1 - shininess).
MATERIAL_FIELDS = ("specular", "shininess", "metallic")
LIGHT_AIM = (0.0, 0.0, 0.7)  # where lights point by default: 0.7 m in front of the camera, where objects are


@dataclass
class Light:
    """A point or directional light, in the camera frame (OpenCV axes), metres.

    Attributes:
        position: (3,) light position (a directional light shines from there towards ``target``).
        color: (3,) linear RGB intensity, about 0..1 per channel for a light at ~1 m.
        directional: parallel rays along ``target - position`` instead of a point source.
        cast_shadow: the light casts shadows where the backend was built with shadows on.
        target: (3,) the point the light is aimed at.
    """

    position: np.ndarray
    color: np.ndarray
    directional: bool = False
    cast_shadow: bool = False
    target: np.ndarray = field(default_factory=lambda: np.array(LIGHT_AIM))


@dataclass
class SceneState:
    """Everything that changes from one rendered frame to the next.

    Indices refer to the meshes the renderer was given by ``set_meshes``.

    Attributes:
        T_cam_mesh: (N, 4, 4) pose of each mesh in the camera frame (OpenCV), metres.
        visible: (N,) bool, which meshes take part in this frame.
        K: (3, 3) intrinsics; width, height: image size in pixels.
        lights: up to ``MAX_LIGHTS`` point lights; ambient: (3,) ambient RGB.
        rgba: (N, 4) colour of each mesh, or None for the colours the meshes came with; textured meshes
            multiply their texture by it (a colour shift).
        materials: (N, 3) per-mesh ``MATERIAL_FIELDS`` in [0, 1], or None for the backend's defaults.
    """

    T_cam_mesh: np.ndarray
    visible: np.ndarray
    K: np.ndarray
    width: int
    height: int
    lights: list[Light] = field(default_factory=list)
    ambient: np.ndarray = field(default_factory=lambda: np.full(3, 0.3))
    rgba: np.ndarray | None = None
    materials: np.ndarray | None = None


@dataclass
class RenderOutput:
    """Renders of B frames.

    Attributes:
        rgb: (B, H, W, 3) uint8; None from ``render_poses(..., rgb=False)``.
        depth: (B, H, W) float32 metric z-depth, 0 where nothing was drawn.
        instance: (B, H, W) int16, k + 1 where mesh k is the visible surface (among the meshes asked
            for in ``mask_ids``; other meshes still occlude), 0 elsewhere.
        masks_full: (B, M, H, W) bool amodal silhouette of each of the M meshes in ``mask_ids`` as if it
            were alone (occluders ignored); None when not asked for.
    """

    rgb: np.ndarray | None
    depth: np.ndarray
    instance: np.ndarray
    masks_full: np.ndarray | None = None

    def masks_visib(self, k: int) -> np.ndarray:
        """(B, H, W) bool visible silhouette of mesh k."""
        return self.instance == k + 1
