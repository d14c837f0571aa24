"""Constant-velocity Kalman filter on an object pose, one time step per frame.

Translation is a plain linear state. Rotation lives on SO(3) as an error state (multiplicative filter):
a nominal rotation ``R`` plus a small rotation-vector error ``phi`` with ``R_true = exp(phi) R``. The
linear filter runs on ``x = [t, v, phi, w]`` (12,); after each update ``phi`` is folded into ``R`` and
reset to 0, so the rotation stays on the manifold and rotation residuals never wrap for small errors.

Velocities are per frame: ``v`` in m/frame, ``w`` in rad/frame, a camera-frame rotation vector applied
on the left, ``R_next = exp(w) R``. Poses are ``T_cam_obj`` (4, 4) float64.

Measurement noise is anisotropic where RGB alone is: an image fixes where the object is seen (across the
viewing ray) much better than how far away it is. A measured translation's noise is ``r_trans`` across the
ray and ``r_depth_rel`` times the distance along it, i.e. the filter treats (u, v) and log z as the
independent measurements they are. A second depth cue (the mask's area, ``update_range``) is fused along
the ray alone.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from rgbtrack.config import conf_defaults, plain
from rgbtrack.geometry.se3 import make_T

_T, _V, _PHI, _W = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)

# The measurement is [t, phi]: a translation and the rotation residual log(R_meas R^T).
_H = np.zeros((6, 12))
_H[0:3, _T] = np.eye(3)
_H[3:6, _PHI] = np.eye(3)


def _check_pose(T, name):
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be finite")
    return T


def _white_accel_q(std):
    """(2, 2) covariance of [position, velocity] after one frame of white acceleration noise of ``std``."""
    return std**2 * np.array([[0.25, 0.5], [0.5, 1.0]])


class PoseKalman:
    """Constant linear and angular velocity filter on ``T_cam_obj``; call ``reset`` first.

    A frame with a measurement is ``predict()`` then ``update(T_meas)``; a frame without one (object
    hidden, tracking lost) is ``predict()`` alone, and the uncertainty grows.

    Args:
        q_trans: std of the unmodelled translational acceleration, m/frame^2 (0.005 at 30 fps is
            about 4.5 m/s^2, a brisk hand motion).
        q_rot: std of the unmodelled angular acceleration, rad/frame^2 (0.03 at 30 fps is about
            27 rad/s^2).
        r_trans: default std of a measured translation, m, per axis.
        r_rot: default std of a measured rotation, rad, per rotation-vector component.
        p0_vel: std of the initial translational velocity after ``reset``, m/frame (0.01 = 0.3 m/s).
        p0_angvel: std of the initial angular velocity after ``reset``, rad/frame (0.05 = 86 deg/s).
        r_depth_rel: std of a measured translation along the viewing ray, as a fraction of the distance
            (the std of log z); None: isotropic ``r_trans`` (the paper's plain filter).
    The values live in the ``kalman`` node of conf/track.yaml (``PoseKalman.from_config()``).
    """

    def __init__(self, q_trans: float, q_rot: float, r_trans: float, r_rot: float, p0_vel: float, p0_angvel: float,
                 r_depth_rel: float | None):
        for name, value in [
            ("q_trans", q_trans),
            ("q_rot", q_rot),
            ("r_trans", r_trans),
            ("r_rot", r_rot),
            ("p0_vel", p0_vel),
            ("p0_angvel", p0_angvel),
        ]:
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        if r_depth_rel is not None and not (np.isfinite(r_depth_rel) and r_depth_rel > 0):
            raise ValueError(f"r_depth_rel must be a positive number or None, got {r_depth_rel}")
        self.r_depth_rel = None if r_depth_rel is None else float(r_depth_rel)
        self.q_trans, self.q_rot = float(q_trans), float(q_rot)
        self.r_trans, self.r_rot = float(r_trans), float(r_rot)
        self.p0_vel, self.p0_angvel = float(p0_vel), float(p0_angvel)

        self._Q = np.zeros((12, 12))
        for blocks, std in [((_T, _V), q_trans), ((_PHI, _W), q_rot)]:
            q = _white_accel_q(std)
            for i, bi in enumerate(blocks):
                for j, bj in enumerate(blocks):
                    self._Q[bi, bj] = q[i, j] * np.eye(3)

        self._x: np.ndarray | None = None  # (12,) [t, v, phi, w]; phi is 0 between calls
        self._R: Rotation | None = None  # nominal rotation
        self._P: np.ndarray | None = None  # (12, 12) covariance

    def reset(self, T0: np.ndarray) -> None:
        """Start at pose T0 (4, 4) with zero velocity, e.g. after a registration."""
        T0 = _check_pose(T0, "T0")
        self._R = Rotation.from_matrix(T0[:3, :3])
        self._x = np.zeros(12)
        self._x[_T] = T0[:3, 3]
        # T0 is itself a measurement, so it starts as uncertain as one.
        stds = np.repeat([self.r_trans, self.p0_vel, self.r_rot, self.p0_angvel], 3)
        self._P = np.diag(stds**2)
        self._P[_T, _T] = self.translation_cov(T0[:3, 3])

    @property
    def initialized(self) -> bool:
        return self._x is not None

    def _require_init(self):
        if self._x is None:
            raise RuntimeError("PoseKalman is not initialised: call reset(T0) first")

    @property
    def pose(self) -> np.ndarray:
        """Current pose estimate T_cam_obj (4, 4)."""
        self._require_init()
        return make_T(self._R.as_matrix(), self._x[_T])

    @property
    def velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """(v (3,) m/frame, w (3,) rad/frame camera-frame rotation vector)."""
        self._require_init()
        return self._x[_V].copy(), self._x[_W].copy()

    def predict(self) -> np.ndarray:
        """Advance one frame at constant velocity and return the predicted pose (4, 4)."""
        self._require_init()
        w = self._x[_W]
        exp_w = Rotation.from_rotvec(w)
        F = np.eye(12)
        F[_T, _V] = np.eye(3)
        # To first order exp(w + dw) exp(phi) R = exp(R_w phi + dw) exp(w) R with R_w = exp(w): the error
        # turns with the nominal rotation and picks up the angular-velocity error.
        F[_PHI, _PHI] = exp_w.as_matrix()
        F[_PHI, _W] = np.eye(3)
        self._x[_T] += self._x[_V]
        self._R = exp_w * self._R
        self._P = F @ self._P @ F.T + self._Q
        return self.pose

    def damp_velocity(self, factor) -> None:
        """Scale the translational velocity by ``factor`` (a number, or (3,) per camera axis) and its
        uncertainty with it: e.g. the depth velocity while no measurement arrives."""
        self._require_init()
        f = np.broadcast_to(np.asarray(factor, np.float64), (3,))
        self._x[_V] *= f
        self._P[_V, :] *= f[:, None]
        self._P[:, _V] *= f[None, :]

    def translation_cov(self, t: np.ndarray, r_trans: float | None = None) -> np.ndarray:
        """(3, 3) noise covariance of a measured translation t (3,): ``r_trans`` across the viewing ray,
        ``r_depth_rel * |t|`` along it (isotropic ``r_trans`` without r_depth_rel)."""
        r_trans = self.r_trans if r_trans is None else float(r_trans)
        if self.r_depth_rel is None:
            return r_trans**2 * np.eye(3)
        dist = float(np.linalg.norm(t))
        n = np.asarray(t, np.float64) / max(dist, 1e-9)
        along = np.outer(n, n)
        return r_trans**2 * (np.eye(3) - along) + (self.r_depth_rel * dist) ** 2 * along

    @classmethod
    def from_config(cls, node=None, **overrides) -> PoseKalman:
        """The filter of the ``kalman`` node of conf/track.yaml, updated by ``node`` and ``overrides``."""
        return cls(**{**conf_defaults("track.yaml", "kalman"), **(plain(node) or {}), **overrides})

    def update(self, T_meas: np.ndarray, r_trans: float | None = None, r_rot: float | None = None) -> np.ndarray:
        """Fuse a measured pose (4, 4) and return the filtered pose (4, 4).

        r_trans (m) and r_rot (rad) override the constructor's measurement stds for this call, e.g. to
        trust a low-scoring refinement less. (A covariance from the contour step's Hessian tracked worse:
        docs/results.md#the-tracker-rebuilt-one-table.)
        """
        self._require_init()
        T_meas = _check_pose(T_meas, "T_meas")
        r_trans = self.r_trans if r_trans is None else float(r_trans)
        r_rot = self.r_rot if r_rot is None else float(r_rot)
        if not (r_trans > 0 and r_rot > 0):
            raise ValueError(f"measurement stds must be positive, got r_trans={r_trans}, r_rot={r_rot}")
        R_meas = np.zeros((6, 6))
        R_meas[:3, :3] = self.translation_cov(T_meas[:3, 3], r_trans)
        R_meas[3:, 3:] = r_rot**2 * np.eye(3)

        # phi is 0 before the update, so the rotation innovation is the residual itself.
        residual = (Rotation.from_matrix(T_meas[:3, :3]) * self._R.inv()).as_rotvec()
        innovation = np.concatenate([T_meas[:3, 3] - self._x[_T], residual])
        S = _H @ self._P @ _H.T + R_meas
        K = np.linalg.solve(S, _H @ self._P).T  # P H^T S^-1, S and P symmetric
        self._x = self._x + K @ innovation
        # Joseph form keeps P symmetric positive definite.
        A = np.eye(12) - K @ _H
        self._P = A @ self._P @ A.T + K @ R_meas @ K.T

        self._R = Rotation.from_rotvec(self._x[_PHI]) * self._R
        self._x[_PHI] = 0.0
        return self.pose

    def update_range(self, distance: float, std: float) -> np.ndarray:
        """Fuse a measured distance (m) of the object's centre from the camera along the estimate's own
        viewing ray, with noise ``std`` (m): a depth cue that says nothing about where the object is seen
        (e.g. the mask's area). -> the filtered pose (4, 4)."""
        self._require_init()
        if not (np.isfinite(distance) and distance > 0 and np.isfinite(std) and std > 0):
            raise ValueError(f"a range measurement needs a positive distance and std, got {distance}, {std}")
        t = self._x[_T]
        H = np.zeros((1, 12))
        H[0, _T] = t / max(float(np.linalg.norm(t)), 1e-9)
        S = float((H @ self._P @ H.T)[0, 0]) + std**2
        K = (self._P @ H.T) / S
        self._x = self._x + K[:, 0] * (distance - float(H[0, _T] @ t))
        A = np.eye(12) - K @ H
        self._P = A @ self._P @ A.T + std**2 * (K @ K.T)
        self._R = Rotation.from_rotvec(self._x[_PHI]) * self._R  # a correlated rotation error moves too
        self._x[_PHI] = 0.0
        return self.pose
