"""Dense correspondences between a crop rendered at one pose and the same crop at another (torch).

The flow head of the refiner learns, for the pixels of a crop rendered at a hypothesis T_A, where each
lands in the observed crop, whose object is at T_B; ``pose_flow`` gives that exactly from the rendered xyz,
and ``pose_from_correspondences`` solves the pose back from such matches. Pixel centres are at integer
coordinates (``rgbtrack.geometry.camera``); flows are in the crop's pixels.
"""

import cv2
import numpy as np
import torch

from rgbtrack.geometry.se3 import check_shape, inv_T, make_T


def map_grid(S: int, stride: int, device=None) -> torch.Tensor:
    """(2, S / stride, S / stride) crop-pixel (u, v) of the samples of a map at 1/stride of an S-pixel crop:
    sample (i, j) is crop pixel (stride * j + stride // 2, stride * i + stride // 2)."""
    c = torch.arange(S // stride, device=device, dtype=torch.float32) * stride + stride // 2
    v, u = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([u, v])


def subsample(x: torch.Tensor, stride: int) -> torch.Tensor:
    """(N, C, S, S) -> (N, C, S / stride, S / stride): the pixels ``map_grid`` samples (no mixing across edges)."""
    o = stride // 2
    return x[..., o::stride, o::stride]


def pose_flow(xyz_A: torch.Tensor, valid_A: torch.Tensor, K: torch.Tensor, T_A: torch.Tensor, T_B: torch.Tensor,
              grid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Where the surface points seen at ``grid`` in a render at T_A project when the object is at T_B.

    xyz_A: (N, 3, h, w) camera-frame points (metres) of the render at T_A, at the crop pixels ``grid``
    (2, h, w); valid_A: (N, h, w) bool; K: (N, 3, 3) the crop's intrinsics; T_A, T_B: (N, 4, 4) T_cam_obj
    -> flow (N, 2, h, w) crop pixels, and (N, h, w) bool: valid in A and in front of the camera at T_B.
    Self-occlusion at T_B is not tested (the observed mask does that where the caller has one).
    """
    n, _, h, w = check_shape(xyz_A, ("N", 3, "h", "w"), "xyz_A").shape
    T = T_B @ inv_T(T_A)  # (N, 4, 4): camera frame at A -> camera frame at B
    p = xyz_A.flatten(2)  # (N, 3, h w)
    q = T[:, :3, :3] @ p + T[:, :3, 3:]
    z = q[:, 2:3]
    uv = (K[:, :2, :2] @ (q[:, :2] / z.clamp_min(1e-6)) + K[:, :2, 2:]).reshape(n, 2, h, w)
    return uv - grid[None], valid_A & (z.reshape(n, h, w) > 1e-6)


def pose_from_correspondences(pts_obj: np.ndarray, uv: np.ndarray, K: np.ndarray, T_init: np.ndarray,
                              min_points: int = 6, reproj_px: float = 2.0) -> np.ndarray:
    """T_cam_obj (4, 4) that projects object points pts_obj (M, 3) onto pixels uv (M, 2) under K (3, 3):
    RANSAC PnP (``cv2.solvePnPRansac``) from T_init (4, 4), refined on its inliers; T_init where fewer than
    ``min_points`` matches, or the solution, are left."""
    if len(pts_obj) < min_points:
        return T_init
    rvec, _ = cv2.Rodrigues(T_init[:3, :3])
    tvec = T_init[:3, 3].reshape(3, 1).copy()
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        pts_obj.astype(np.float64), uv.astype(np.float64), K.astype(np.float64), None, rvec, tvec,
        useExtrinsicGuess=True, iterationsCount=50, reprojectionError=reproj_px, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or inliers is None or len(inliers) < min_points or tvec[2, 0] <= 0:
        return T_init
    i = inliers[:, 0]
    rvec, tvec = cv2.solvePnPRefineLM(pts_obj[i].astype(np.float64), uv[i].astype(np.float64),
                                      K.astype(np.float64), None, rvec, tvec)
    return make_T(cv2.Rodrigues(rvec)[0], tvec[:, 0])
