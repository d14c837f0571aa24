"""Rotation hypotheses: icosphere viewpoint grids and symmetry-aware clustering (numpy).

Grid rotations are ``R_cam_obj``: they map object-frame directions to the OpenCV camera frame. Random
rotations (Haar measure) come from scipy: ``Rotation.random(n, rng=rng).as_matrix()``.
"""

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from rgbtrack.geometry.se3 import check_shape


def icosphere_views(subdivisions=1):
    """Unit view directions at the vertices of an icosphere: (10 * 4**subdivisions + 2, 3), 42 for 1."""
    v = np.asarray(trimesh.creation.icosphere(subdivisions=subdivisions).vertices, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def view_rotation(view_dirs):
    """Rotation of an object seen by a camera placed along ``view_dirs`` from it, looking at its centre.

    view_dirs: (..., 3) object-frame directions from the object centre to the camera (any length > 0)
    -> R_cam_obj: (..., 3, 3). The object's +z appears up in the image (camera -y); a camera on the
    z axis, where that is undefined, uses the object's +y instead. Since the camera looks at the
    centre, R_cam_obj @ view_dir points along camera -z.
    """
    view_dirs = check_shape(view_dirs, (..., 3), "view_dirs").astype(np.float64)
    norm = np.linalg.norm(view_dirs, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError("view_dirs must be non-zero vectors")
    z = -view_dirs / norm
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), z.shape).copy()
    up[np.abs(z[..., 2]) > 1 - 1e-6] = (0.0, 1.0, 0.0)
    # Camera y points down, so it is minus the part of `up` orthogonal to the viewing axis.
    y = -(up - (up * z).sum(-1, keepdims=True) * z)
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    x = np.cross(y, z)
    # Rows are the camera axes in object coordinates, i.e. R_cam_obj = R_obj_cam^T.
    return np.stack([x, y, z], axis=-2)


def rotation_grid(subdivisions=1, n_inplane=6):
    """FoundationPose's hypothesis grid: icosphere views times in-plane rotations about camera z.

    -> R_cam_obj: (n_views * n_inplane, 3, 3), (252, 3, 3) by default, ordered view-major;
    entry (v, k) is R_z(2 pi k / n_inplane) @ view_rotation(view v).
    """
    R_views = view_rotation(icosphere_views(subdivisions))
    angles = 2 * np.pi * np.arange(n_inplane) / n_inplane
    R_inplane = Rotation.from_rotvec(angles[:, None] * np.array([0.0, 0.0, 1.0])).as_matrix()
    return (R_inplane[None] @ R_views[:, None]).reshape(-1, 3, 3)


def cluster_rotations(R, sym_R, min_angle_rad=np.pi / 6):
    """Greedy symmetry-aware thinning: keep R[i] if it is >= min_angle_rad (30 deg) from all kept ones.

    R: (N, 3, 3) R_cam_obj, sym_R: (S, 3, 3) rotations of the object's symmetry group (identity
    included) -> (K,) int64 indices into R, increasing. The distance of R_i to R_j is
    min_s angle(R_i, R_j @ sym_R[s]), as poses related by a symmetry render the same image.
    """
    R = check_shape(R, ("N", 3, 3), "R")
    sym_R = check_shape(sym_R, ("S", 3, 3), "sym_R")
    # angle(R_i, R_j S) >= a  <=>  trace(R_i^T R_j S) <= 1 + 2 cos(a), and trace(M S) = <M, S^T>.
    max_trace = 1.0 + 2.0 * np.cos(min_angle_rad)
    sym_T = sym_R.swapaxes(-1, -2).reshape(-1, 9)
    kept = []
    for i in range(len(R)):
        M = (R[i].T @ R[kept]).reshape(-1, 9)
        if not kept or (M @ sym_T.T).max() <= max_trace:
            kept.append(i)
    return np.asarray(kept, dtype=np.int64)
