"""Dense correspondences between a crop rendered at one pose and the same crop at another (torch).

The flow head of the refiner learns, for the pixels of a crop rendered at a hypothesis T_A, where each
lands in the observed crop, whose object is at T_B; ``pose_flow`` gives that exactly from the rendered xyz,
and ``pose_gauss_newton`` solves the pose back from such matches (weighted, robust Gauss-Newton; RANSAC PnP
measured worse on the flow head's matches: docs/results.md). Pixel centres are at integer
coordinates (``rgbtrack.geometry.camera``); flows are in the crop's pixels.
"""

import numpy as np
import torch

from rgbtrack.geometry.camera import project_points, projection_jacobian
from rgbtrack.geometry.se3 import apply_centred_increment, centred_jacobian, check_shape, inv_T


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


def pose_gauss_newton(pts_obj: np.ndarray, uv: np.ndarray, w: np.ndarray, K: np.ndarray, T_init: np.ndarray,
                      iterations: int = 10, huber_px: float = 2.0, damping: float = 1e-6) -> np.ndarray:
    """T_cam_obj (4, 4) from T_init by weighted, Huber-robust Gauss-Newton on the SE(3) increment (rotation
    about the object's centre and translation, camera axes): object points pts_obj (M, 3) should project
    onto uv (M, 2) under K (3, 3); w (M,) their weights. Residuals beyond ``huber_px``, or twice the median
    residual while that is larger, are down-weighted; ``damping`` times the Hessian's mean diagonal keeps a
    step from running where few points constrain it."""
    T = np.array(T_init, np.float64)
    for _ in range(iterations):
        q = pts_obj @ T[:3, :3].T  # the points about the object's centre, camera axes
        p = q + T[:3, 3]
        if (p[:, 2] <= 1e-6).any():
            break
        r = (project_points(p, K) - uv).reshape(-1)  # (2M,)
        J = centred_jacobian(q[:, None, :], projection_jacobian(p, K)).reshape(-1, 6)  # (2M, 6)
        a = np.abs(r)
        delta = max(huber_px, 2.0 * float(np.median(a)))  # far from the solution every residual is large
        robust = np.where(a <= delta, 1.0, delta / np.maximum(a, 1e-9))
        wr = np.repeat(w, 2) * robust
        H = (J * wr[:, None]).T @ J
        H += damping * np.mean(np.diag(H)) * np.eye(6)
        T = apply_centred_increment(T, -np.linalg.solve(H, (J * wr[:, None]).T @ r))
    return T
