"""Rigid transforms and rotations, one implementation for numpy arrays and torch tensors.

Transforms are named by frames: ``T_cam_obj`` (4, 4) maps object points to camera points,
``p_cam = R @ p_obj + t``. Angles are in radians, translations in metres.
"""

import numpy as np
import torch
from kornia.geometry import conversions
from scipy.spatial.transform import Rotation


def check_shape(x, shape, name):
    """Return ``x`` as an array (torch tensors pass unchanged) after checking its shape (the one input check
    of the package, like kornia's ``KORNIA_CHECK_SHAPE``; ValueError naming ``name`` when it does not fit).

    shape: tuple of ints and names (str, any size), optionally led by ``...`` for any leading dims,
    e.g. ``(..., "N", 3)``.
    """
    x = x if isinstance(x, torch.Tensor) else np.asarray(x)
    trailing = shape[1:] if shape[:1] == (...,) else shape
    ok = x.ndim >= len(trailing) if shape[:1] == (...,) else x.ndim == len(trailing)
    tail = x.shape[x.ndim - len(trailing) :]
    ok = ok and all(isinstance(s, str) or s == d for s, d in zip(trailing, tail, strict=True))
    if not ok:
        want = ", ".join("..." if s is ... else str(s) for s in shape) + ("," if len(shape) == 1 else "")
        raise ValueError(f"{name} must have shape ({want}), got {tuple(x.shape)}")
    return x


def _zeros(shape, like):
    """Float zeros of ``shape`` with the array type, dtype and device of ``like``."""
    if isinstance(like, torch.Tensor):
        return torch.zeros(shape, dtype=torch.promote_types(like.dtype, torch.float32), device=like.device)
    return np.zeros(shape, dtype=np.result_type(like, np.float32))


def _like(value, like):
    """``value`` (number or array) converted to the array type, float dtype and device of ``like``."""
    out = _zeros((), like)
    if isinstance(like, torch.Tensor):
        return torch.as_tensor(value, dtype=out.dtype, device=out.device)
    return np.asarray(value, dtype=out.dtype)


def make_T(R, t):
    """Homogeneous transform from rotation and translation.

    R: (..., 3, 3), t: (..., 3) -> T: (..., 4, 4); leading dims broadcast.
    """
    R = check_shape(R, (..., 3, 3), "R")
    t = check_shape(t, (..., 3), "t")
    T = _zeros(tuple(np.broadcast_shapes(R.shape[:-2], t.shape[:-1])) + (4, 4), R)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def inv_T(T):
    """Inverse of rigid transforms using R^T (exact for rotations, no general matrix inverse).

    T: (..., 4, 4) -> (..., 4, 4); e.g. inv_T(T_cam_obj) = T_obj_cam.
    """
    T = check_shape(T, (..., 4, 4), "T")
    R_inv = T[..., :3, :3].swapaxes(-1, -2)
    return make_T(R_inv, -(R_inv @ T[..., :3, 3:])[..., 0])


def transform_points(T, pts):
    """Apply rigid transforms to point sets.

    T: (..., 4, 4), pts: (..., N, 3) -> (..., N, 3); leading dims broadcast.
    """
    T = check_shape(T, (..., 4, 4), "T")
    pts = check_shape(pts, (..., "N", 3), "pts")
    return pts @ T[..., :3, :3].swapaxes(-1, -2) + T[..., None, :3, 3]


def rotation_angle(R_a, R_b):
    """Geodesic angle in radians in [0, pi] between rotations.

    R_a, R_b: (..., 3, 3) -> (...). Uses atan2(sin, cos) of the relative rotation instead of a clipped
    arccos(trace), which loses all precision for small angles (float32 arccos is blind below ~0.02 deg).
    In torch the gradient is undefined at exactly zero angle.
    """
    R_a = check_shape(R_a, (..., 3, 3), "R_a")
    R_b = check_shape(R_b, (..., 3, 3), "R_b")
    xp = torch if isinstance(R_a, torch.Tensor) else np
    R = R_a.swapaxes(-1, -2) @ R_b
    cos = (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0) / 2.0
    # |vee(R - R^T)| = 2 sin(angle)
    skew = xp.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    sin = (skew**2).sum(-1) ** 0.5 / 2.0
    return xp.arctan2(sin, cos)


def axis_angle_to_matrix(rotvec):
    """Rotation matrices from rotation vectors (unit axis * angle in radians).

    rotvec: (..., 3) -> (..., 3, 3). Torch goes through kornia (differentiable), numpy through scipy.
    """
    rotvec = check_shape(rotvec, (..., 3), "rotvec")
    if isinstance(rotvec, torch.Tensor):
        return conversions.axis_angle_to_rotation_matrix(rotvec)
    R = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix()
    return R.reshape(rotvec.shape[:-1] + (3, 3))


def matrix_to_axis_angle(R):
    """Rotation vectors with angle in [0, pi] from rotation matrices.

    R: (..., 3, 3) -> (..., 3). Torch goes through kornia, numpy through scipy.
    """
    R = check_shape(R, (..., 3, 3), "R")
    if isinstance(R, torch.Tensor):
        return conversions.rotation_matrix_to_axis_angle(R)
    rotvec = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec()
    return rotvec.reshape(R.shape[:-2] + (3,))


def rotation_6d_to_matrix(x):
    """Rotation matrices from the continuous 6D representation (Zhou et al. 2019), by Gram-Schmidt.

    x: (..., 6) torch -> (..., 3, 3). The two 3-vectors become the first two ROWS of R (PyTorch3D
    convention), so the inverse map is ``R[..., :2, :].reshape(..., 6)``.
    """
    x = torch.as_tensor(check_shape(x, (..., 6), "x"))
    b1 = torch.nn.functional.normalize(x[..., :3], dim=-1)
    a2 = x[..., 3:]
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2, dim=-1)], dim=-2)


def apply_centred_increment(T, xi):
    """T_cam_obj (4, 4) numpy moved by xi (6,): a rotation by the rotation vector xi[:3] about the object's
    centre and a translation xi[3:], both in camera axes (R+ = exp(xi[:3]) R, t+ = t + xi[3:]).

    Its Jacobian for a camera-frame point p = R q + t is dp = xi[:3] x (R q) + xi[3:] (``centred_jacobian``).
    """
    out = np.array(T, np.float64)
    out[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix() @ out[:3, :3]
    out[:3, 3] += xi[3:]
    return out


def centred_jacobian(q, g):
    """d (g . p) / d xi of ``apply_centred_increment`` for rows g (..., 3) of a derivative with respect to the
    camera-frame point and q (..., 3) the point relative to the object's centre (R q): (..., 6), since
    g . (w x q) = w . (q x g)."""
    return np.concatenate([np.cross(q, g), g], -1)
