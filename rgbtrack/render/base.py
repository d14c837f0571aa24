"""The renderer interface both backends implement, and the OpenCV <-> OpenGL conversion (only here).

A backend draws one frame (``_draw``); this base class turns draws into ``RenderOutput``: masks come from
depth tests between the full frame and each asked-for mesh drawn alone, so both backends produce the same
kind of masks without anti-aliased segmentation colours.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np
import trimesh

from rgbtrack.render.types import Light, RenderOutput, SceneState

MAX_LIGHTS = 4
# z-depth agreement that counts as "the same surface" when a mesh drawn alone is compared with the frame.
DEPTH_TOL_M = 1e-4

# OpenCV camera axes (x right, y down, z forward) -> OpenGL camera axes (x right, y up, z backward).
T_GL_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def gl_frustum(K: np.ndarray, width: int, height: int, near: float) -> tuple[float, float, float, float]:
    """(left, right, bottom, top) of the near plane of an OpenGL frustum that reproduces pinhole K.

    Pixel centres sit at integer coordinates, so the image spans [-0.5, width - 0.5] in u.
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    left = (-0.5 - cx) / fx * near
    right = (width - 0.5 - cx) / fx * near
    top = (cy + 0.5) / fy * near
    bottom = -(height - 0.5 - cy) / fy * near
    return left, right, bottom, top


def gl_projection(K: np.ndarray, width: int, height: int, near: float, far: float) -> np.ndarray:
    """(4, 4) OpenGL projection matrix (glFrustum) for pinhole K."""
    left, r, b, t = gl_frustum(K, width, height, near)
    P = np.zeros((4, 4))
    P[0, 0] = 2 * near / (r - left)
    P[0, 2] = (r + left) / (r - left)
    P[1, 1] = 2 * near / (t - b)
    P[1, 2] = (t + b) / (t - b)
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


def default_lights() -> list[Light]:
    """One white light just above the camera: a neutral set-up for crops and tests."""
    return [Light(position=np.array([0.0, -0.2, 0.0]), color=np.array([0.8, 0.8, 0.8]))]


class Renderer(ABC):
    """Renders the meshes given to ``set_meshes`` at poses in the camera frame.

    Subclasses implement ``_load`` and ``_draw``; everything else is shared.
    """

    near = 0.01
    far = 20.0

    def __init__(self) -> None:
        self.meshes: list[trimesh.Trimesh] = []

    def set_meshes(self, meshes: Sequence[trimesh.Trimesh]) -> None:
        """Register the meshes (metres, any visuals) that later states refer to by index."""
        if not meshes:
            raise ValueError("set_meshes: need at least one mesh")
        self.meshes = list(meshes)
        self._load(self.meshes)

    @abstractmethod
    def _load(self, meshes: list[trimesh.Trimesh]) -> None:
        """Upload the meshes to the backend."""

    @abstractmethod
    def _draw(self, state: SceneState, only: int | None, rgb: bool) -> tuple[np.ndarray | None, np.ndarray]:
        """Draw one frame: (rgb (H, W, 3) uint8 or None, depth (H, W) float32 z-depth, 0 = nothing).

        ``only``: draw just that mesh (for masks); ``rgb``: False when only depth is needed.
        """

    def set_texture(self, mesh_id: int, image: np.ndarray) -> None:
        """Replace the texture image of a textured mesh (e.g. per scene), without reloading the meshes.

        image: (H, W, 3) uint8 RGB; resized to the mesh's texture size where the backend needs it.
        """
        if not 0 <= mesh_id < len(self.meshes):
            raise ValueError(f"set_texture: no mesh {mesh_id} (the renderer has {len(self.meshes)})")
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] < 3 or image.dtype != np.uint8:
            raise ValueError(f"set_texture: need an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
        self._set_texture(mesh_id, image)

    @abstractmethod
    def _set_texture(self, mesh_id: int, image: np.ndarray) -> None:
        """Upload a new texture image for mesh ``mesh_id`` (ValueError if it has no texture)."""

    def close(self) -> None:  # noqa: B027 - optional for backends
        """Free GL resources (optional; the process exit frees them too)."""

    def _check_state(self, state: SceneState) -> None:
        n = len(self.meshes)
        if n == 0:
            raise ValueError("renderer has no meshes: call set_meshes first")
        if state.T_cam_mesh.shape != (n, 4, 4) or state.visible.shape != (n,):
            raise ValueError(
                f"scene state has poses {state.T_cam_mesh.shape} / visible {state.visible.shape} "
                f"for {n} meshes"
            )
        if len(state.lights) > MAX_LIGHTS:
            raise ValueError(f"at most {MAX_LIGHTS} lights, got {len(state.lights)}")

    def render(self, state: SceneState, mask_ids: Sequence[int] = (), amodal: bool = False) -> RenderOutput:
        """Render one frame of the scene.

        Args:
            state: poses, visibility, camera and lights.
            mask_ids: meshes whose visible silhouettes go into ``instance`` (and ``masks_full``).
            amodal: also return each asked-for mesh's full silhouette.

        Returns:
            RenderOutput with B = 1.
        """
        self._check_state(state)
        rgb, depth = self._draw(state, None, True)
        instance = np.zeros(depth.shape, np.int16)
        full = np.zeros((len(mask_ids), *depth.shape), bool)
        n_visible = int(state.visible.sum())
        for j, k in enumerate(mask_ids):
            if not state.visible[k]:
                continue
            alone = depth if n_visible == 1 else self._draw(state, k, False)[1]
            full[j] = alone > 0
            instance[full[j] & (np.abs(depth - alone) <= DEPTH_TOL_M)] = j + 1
        return RenderOutput(
            rgb=rgb[None], depth=depth[None], instance=instance[None], masks_full=full[None] if amodal else None
        )

    def render_poses(
        self,
        mesh_id: int,
        T_cam_obj: np.ndarray,
        K: np.ndarray,
        width: int,
        height: int,
        lights: list[Light] | None = None,
        ambient: np.ndarray | None = None,
        rgb: bool = True,
    ) -> RenderOutput:
        """Render one mesh alone at B poses (e.g. pose hypotheses into crop windows).

        Args:
            mesh_id: index of the mesh.
            T_cam_obj: (B, 4, 4) poses in the camera frame.
            K: (B, 3, 3) or (3, 3) intrinsics (a crop's K renders straight into the crop).
            width, height: output size.
            rgb: False for silhouettes and depth alone (no colour is read back: the bank's 2562 views and
                the tracker's silhouettes render faster).

        Returns:
            RenderOutput with instance = 1 on the object; rgb None when not asked for.
        """
        T_cam_obj = np.asarray(T_cam_obj, np.float64).reshape(-1, 4, 4)
        Ks = np.broadcast_to(np.asarray(K, np.float64), (len(T_cam_obj), 3, 3))
        n = len(self.meshes)
        visible = np.zeros(n, bool)
        visible[mesh_id] = True
        rgbs, depths = [], []
        for T, Kb in zip(T_cam_obj, Ks, strict=True):
            poses = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
            poses[mesh_id] = T
            state = SceneState(
                T_cam_mesh=poses, visible=visible, K=Kb, width=width, height=height,
                lights=default_lights() if lights is None else lights,
                ambient=np.full(3, 0.4) if ambient is None else ambient,
            )
            self._check_state(state)
            colour, depth = self._draw(state, None, rgb)
            rgbs.append(colour)
            depths.append(depth)
        depth = np.stack(depths)
        return RenderOutput(rgb=np.stack(rgbs) if rgb else None, depth=depth, instance=(depth > 0).astype(np.int16))
