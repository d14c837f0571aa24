"""Pose error functions with bop_toolkit's uniform signature ``f(R_est, t_est, R_gt, t_gt, pts)`` (numpy, metres).

R: (3, 3), t: (3,), pts: (P, 3) model points in the object frame.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _transform(R: np.ndarray, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ np.asarray(R).T + np.asarray(t).reshape(1, 3)


def add(R_est, t_est, R_gt, t_gt, pts) -> float:
    """Average distance between corresponding model points (Hinterstoisser et al. 2012)."""
    return float(np.linalg.norm(_transform(R_est, t_est, pts) - _transform(R_gt, t_gt, pts), axis=1).mean())


def adds(R_est, t_est, R_gt, t_gt, pts) -> float:
    """Average distance from each ground-truth point to the nearest estimated point (symmetric objects)."""
    tree = cKDTree(_transform(R_est, t_est, pts))
    dist, _ = tree.query(_transform(R_gt, t_gt, pts), k=1)
    return float(dist.mean())
