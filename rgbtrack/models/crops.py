"""Rendered/observed crop pairs around pose hypotheses: what the refine and score networks look at.

One function for training, validation and inference, so the networks see the same crops everywhere
(FoundationPose's "box_3d" window, the renderer drawing straight into the crop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from rgbtrack.geometry.crop import box_3d, crop_K, crop_window, warp_to_crop
from rgbtrack.render.base import Renderer


@dataclass
class CropPairs:
    """N crop pairs of size S.

    Attributes:
        rgb_A: (N, S, S, 3) uint8, the mesh rendered at each hypothesis.
        depth_A: (N, S, S) float32 metres, 0 off the object.
        rgb_B: (N, S, S, 3) uint8, the observed image warped into the same window.
        depth_B: (N, S, S) float32 metres, or None without an observed depth.
        K_crop: (N, 3, 3) intrinsics of each crop.
        T_cam_obj: (N, 4, 4) the hypotheses the crops are centred on.
    """

    rgb_A: np.ndarray
    depth_A: np.ndarray
    rgb_B: np.ndarray
    depth_B: np.ndarray | None
    K_crop: np.ndarray
    T_cam_obj: np.ndarray


def crop_pairs(
    renderer: Renderer,
    mesh_id: int,
    rgb: np.ndarray,
    depth: np.ndarray | None,
    K: np.ndarray,
    T_cam_obj: np.ndarray,
    radius: float,
    crop_ratio: float,
    size: int,
) -> CropPairs:
    """Render the mesh at N hypotheses into their crop windows and warp the observation into the same windows.

    Args:
        renderer: holds the mesh as ``mesh_id``.
        rgb: (H, W, 3) uint8 observed image; depth: (H, W) metres or None.
        K: (3, 3) intrinsics of the image.
        T_cam_obj: (N, 4, 4) hypotheses.
        radius: half the mesh diameter, metres; the window spans radius * crop_ratio around each centre.
        size: crop side S in pixels.
    """
    T_cam_obj = np.asarray(T_cam_obj, np.float64).reshape(-1, 4, 4)
    n = len(T_cam_obj)
    K = np.asarray(K, np.float64)
    boxes = box_3d(np.broadcast_to(K, (n, 3, 3)), T_cam_obj[:, :3, 3], radius * crop_ratio)
    A = crop_window(boxes, (size, size))
    K_crop = crop_K(K, A)
    ren = renderer.render_poses(mesh_id, T_cam_obj, K_crop, size, size)
    A_t = torch.as_tensor(A, dtype=torch.float32)
    img = torch.as_tensor(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]
    rgb_B = warp_to_crop(img, A_t, (size, size)).permute(0, 2, 3, 1).numpy()
    depth_B = None
    if depth is not None:
        d = torch.as_tensor(np.asarray(depth, np.float32))[None, None]
        depth_B = warp_to_crop(d, A_t, (size, size), mode="nearest")[:, 0].numpy()
    return CropPairs(
        rgb_A=ren.rgb, depth_A=ren.depth.astype(np.float32), rgb_B=rgb_B, depth_B=depth_B,
        K_crop=K_crop.astype(np.float32), T_cam_obj=T_cam_obj,
    )
