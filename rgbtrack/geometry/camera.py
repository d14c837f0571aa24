"""Pinhole camera: projection, back-projection and validated intrinsics.

OpenCV camera frame (x right, y down, z forward); pixel centres at integer coordinates, so pixel
(0, 0) covers [-0.5, 0.5]^2 and an image of width W spans [-0.5, W - 0.5].
"""

from dataclasses import dataclass

import numpy as np
import torch

from rgbtrack.geometry.se3 import check_shape, make_T

# A principal point may sit off-centre (crops, shifted sensors), but one beyond this fraction of the
# image size outside it almost always means intrinsics written for another resolution.
_MAX_PRINCIPAL_POINT_OUTSIDE = 0.1


def project_points(pts_cam, K):
    """Project camera-frame points to pixels.

    pts_cam: (..., N, 3) metres, K: (..., 3, 3) -> uv: (..., N, 2) pixels; leading dims broadcast.
    Points need z > 0; z = 0 gives inf/nan.
    """
    pts_cam = check_shape(pts_cam, (..., "N", 3), "pts_cam")
    K = check_shape(K, (..., 3, 3), "K")
    uvw = pts_cam @ K.swapaxes(-1, -2)
    return uvw[..., :2] / uvw[..., 2:3]


def projection_jacobian(pts_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """d uv / d p of ``project_points`` at camera-frame points pts_cam (M, 3) under K (3, 3) (no skew)
    -> (M, 2, 3)."""
    X, Y, Z = pts_cam[:, 0], pts_cam[:, 1], pts_cam[:, 2]
    J = np.zeros((len(pts_cam), 2, 3))
    J[:, 0, 0], J[:, 0, 2] = K[0, 0] / Z, -K[0, 0] * X / Z**2
    J[:, 1, 1], J[:, 1, 2] = K[1, 1] / Z, -K[1, 1] * Y / Z**2
    return J


def backproject(uv, z, K):
    """Camera-frame points at depth ``z`` (along the optical axis, not the ray) seen at pixels ``uv``.

    uv: (..., N, 2) pixels, z: (..., N) metres, K: (..., 3, 3) with K[2] = (0, 0, 1)
    -> (..., N, 3); leading dims broadcast.
    """
    uv = check_shape(uv, (..., "N", 2), "uv")
    z = check_shape(z, (..., "N"), "z")
    K = check_shape(K, (..., 3, 3), "K")
    xp = torch if isinstance(uv, torch.Tensor) else np
    fx, fy = K[..., None, 0, 0], K[..., None, 1, 1]
    skew, cx, cy = K[..., None, 0, 1], K[..., None, 0, 2], K[..., None, 1, 2]
    y = (uv[..., 1] - cy) / fy
    x = (uv[..., 0] - cx - skew * y) / fx
    return xp.stack([x, y, xp.ones_like(x)], -1) * z[..., None]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a ``width`` x ``height`` image (pixels), validated on construction.

    Raises ValueError for a non-positive focal length or image size, or a principal point more than
    10% of the image size outside the image (e.g. a cam_K.txt for another resolution).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self):
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (self.width > 0 and self.height > 0):
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        for name, c, size in (("cx", self.cx, self.width), ("cy", self.cy, self.height)):
            margin = _MAX_PRINCIPAL_POINT_OUTSIDE * size
            if not (-0.5 - margin <= c <= size - 0.5 + margin):
                raise ValueError(
                    f"principal point {name}={c} is far outside the {self.width}x{self.height} image; "
                    "do the intrinsics belong to another resolution?"
                )

    @property
    def K(self):
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_K(cls, K, width, height):
        """Intrinsics from a (3, 3) camera matrix without skew (e.g. a BOP cam_K)."""
        K = check_shape(K, (3, 3), "K")
        K = np.asarray(K.tolist(), dtype=np.float64)
        if K[0, 1] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
            raise ValueError(f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    def scaled(self, factor):
        """Intrinsics of the image resized to round(factor * size), e.g. by cv2.resize.

        The exact per-axis scale is new_size / size; with pixel centres at integers the principal
        point maps as c' = (c + 0.5) * s - 0.5 (the half-pixel shift matters at low resolution).
        """
        width, height = round(self.width * factor), round(self.height * factor)
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, width, height
        )


def poses_on_ray(R: np.ndarray, uv: np.ndarray, z, K: np.ndarray) -> np.ndarray:
    """Pose hypotheses: rotations R (N, 3, 3) with the object's centre seen at pixel uv (2,) or (N, 2) at
    depth z (a number or (N,), metres along the optical axis) -> T_cam_obj (N, 4, 4).

    The one builder of "rotations at the mask centre at depth z" that registration, recovery, training
    groups and the scripts share."""
    R = np.asarray(R, np.float64)
    n = len(R)
    uv = np.broadcast_to(np.asarray(uv, np.float64), (n, 2))
    z = np.broadcast_to(np.asarray(z, np.float64), (n,))
    return make_T(R, backproject(uv, z, np.asarray(K, np.float64)))
