"""Pose perturbations for training samples and symmetry-aware pose errors (numpy, metres and radians)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from rgbtrack.geometry.se3 import rotation_angle


def random_rotations(n: int, rng: np.random.Generator, max_angle: float, min_angle: float = 0.0) -> np.ndarray:
    """n rotations about uniformly random axes, angle uniform in [min_angle, max_angle] -> (n, 3, 3)."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(min_angle, max_angle, size=(n, 1))
    return Rotation.from_rotvec(axes * angles).as_matrix()


def perturb_poses(
    T_cam_obj: np.ndarray,
    rng: np.random.Generator,
    trans_max: tuple[float, float, float],
    rot_max: float,
    rot_min: float = 0.0,
) -> np.ndarray:
    """Perturb poses in the camera frame, as the refiner corrects them (t + dt, dR @ R).

    T_cam_obj: (N, 4, 4); trans_max: per-axis bound of the uniform translation offset, metres;
    rot_max/rot_min: bounds of the rotation angle about a random axis, radians -> (N, 4, 4).
    """
    T = np.array(T_cam_obj, np.float64).reshape(-1, 4, 4)
    n = len(T)
    T[:, :3, 3] += rng.uniform(-1.0, 1.0, size=(n, 3)) * np.asarray(trans_max, np.float64)
    T[:, :3, :3] = random_rotations(n, rng, rot_max, rot_min) @ T[:, :3, :3]
    return T


def perturb_poses_gaussian(
    T_cam_obj: np.ndarray, rng: np.random.Generator, trans_std: tuple[float, float, float], rot_std: float
) -> np.ndarray:
    """MegaPose's perturbation, in the camera frame as the refiner corrects them (t + dt, dR @ R).

    T_cam_obj: (N, 4, 4); trans_std: per-axis std of the Gaussian translation offset, metres; rot_std: std
    of each of the three Euler angles (xyz) of dR, radians -> (N, 4, 4).
    """
    T = np.array(T_cam_obj, np.float64).reshape(-1, 4, 4)
    n = len(T)
    T[:, :3, 3] += rng.normal(size=(n, 3)) * np.asarray(trans_std, np.float64)
    T[:, :3, :3] = Rotation.from_euler("xyz", rng.normal(0.0, rot_std, size=(n, 3))).as_matrix() @ T[:, :3, :3]
    return T


def closest_symmetric(T_gt: np.ndarray, T_ref: np.ndarray, symmetries: np.ndarray) -> np.ndarray:
    """For each reference pose, the symmetric equivalent of the ground truth nearest to it in rotation.

    T_gt: (4, 4); T_ref: (N, 4, 4); symmetries: (S, 4, 4) object-frame transforms, identity included
    -> (N, 4, 4). Training targets use it, so a symmetric object is never pushed to an arbitrary twin.
    """
    twins = T_gt[None] @ symmetries  # (S, 4, 4)
    ang = rotation_angle(T_ref[:, None, :3, :3], twins[None, :, :3, :3])  # (N, S)
    return twins[np.argmin(ang, axis=1)]


def symmetric_rotation_error(R_est: np.ndarray, R_gt: np.ndarray, symmetries: np.ndarray) -> np.ndarray:
    """Smallest geodesic angle between R_est (N, 3, 3) and the symmetric twins of R_gt (3, 3) -> (N,) radians."""
    twins = R_gt[None] @ symmetries[:, :3, :3]
    return rotation_angle(np.asarray(R_est)[:, None], twins[None]).min(axis=1)
