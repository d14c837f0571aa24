"""Pose error functions with bop_toolkit's uniform signatures (numpy, metres, radians inside).

R: (3, 3), t: (3,) metres, pts: (P, 3) model points in the object frame (metres), K: (3, 3) pinhole
intrinsics, symmetries: (S, 4, 4) object-frame transforms in metres, identity included, as produced by
``rgbtrack.geometry.symmetry.symmetry_transforms`` (``ObjectModel.symmetries``). A symmetry T maps
the model onto itself, so the ground-truth pose T_gt is equivalent to T_gt @ T for every T in the group.

Definitions follow bop_toolkit (``bop_toolkit_lib/pose_error.py``, ``visibility.py``): ``add``/``adds``
(= ``adi``), ``re``/``te``, ``mssd``, ``mspd`` and ``vsd`` (BOP19 visibility, "step" cost).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from rgbtrack.geometry.se3 import make_T

# Largest number of transformed points held at once by the symmetry-aware errors (memory bound).
_CHUNK_POINTS = 2_000_000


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


adi = adds  # bop_toolkit's name for ADD-S


def re(R_est, R_gt) -> float:
    """Rotation error in DEGREES (as bop_toolkit): the angle of R_est @ R_gt^T, in [0, 180].

    R_est, R_gt: (3, 3). Computed as atan2(sin, cos) of the relative rotation, which stays accurate near
    0 and 180 degrees, where bop_toolkit's arccos of the trace loses precision.
    """
    M = np.asarray(R_est, np.float64) @ np.asarray(R_gt, np.float64).T
    cos = (np.trace(M) - 1.0) / 2.0
    sin = np.linalg.norm([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]]) / 2.0
    return float(np.degrees(np.arctan2(sin, cos)))


def te(t_est, t_gt) -> float:
    """Translation error in metres: ||t_est - t_gt||. t_est, t_gt: (3,)."""
    return float(np.linalg.norm(np.asarray(t_est, np.float64).reshape(3) - np.asarray(t_gt, np.float64).reshape(3)))


def _gt_sym_poses(R_gt, t_gt, symmetries) -> tuple[np.ndarray, np.ndarray]:
    """(S, 3, 3), (S, 3): the ground-truth pose composed with each symmetry, T_gt @ T_sym."""
    R_gt = np.asarray(R_gt, np.float64)
    t_gt = np.asarray(t_gt, np.float64).reshape(3)
    if symmetries is None:
        symmetries = np.eye(4)[None]
    S = np.asarray(symmetries, np.float64).reshape(-1, 4, 4)
    if len(S) == 0:
        raise ValueError("symmetries: need at least one transform (the identity)")
    return R_gt @ S[:, :3, :3], S[:, :3, 3] @ R_gt.T + t_gt


def _min_over_symmetries(per_sym, R_syms, t_syms, n_pts) -> float:
    """min over symmetries of ``per_sym(R (s, 3, 3), t (s, 3)) -> (s,)``, in chunks bounded in memory."""
    step = max(1, _CHUNK_POINTS // max(n_pts, 1))
    return float(min(per_sym(R_syms[i:i + step], t_syms[i:i + step]).min() for i in range(0, len(R_syms), step)))


def mssd(R_est, t_est, R_gt, t_gt, pts, symmetries) -> float:
    """Maximum Symmetry-aware Surface Distance (BOP19), metres.

    min over symmetries T of max over points of ||(R_est p + t_est) - (T_gt T) p||.
    pts: (P, 3); symmetries: (S, 4, 4) with the identity (None = identity only).
    """
    pts = np.asarray(pts, np.float64)
    pts_est = _transform(R_est, t_est, pts)
    R_s, t_s = _gt_sym_poses(R_gt, t_gt, symmetries)

    def per_sym(R, t):  # (s, P, 3) points of the ground truth in each symmetric pose
        pts_gt = np.einsum("sij,pj->spi", R, pts) + t[:, None, :]
        return np.linalg.norm(pts_est[None] - pts_gt, axis=2).max(axis=1)

    return _min_over_symmetries(per_sym, R_s, t_s, len(pts))


def _project(K: np.ndarray, pts_cam: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points -> (..., 2) pixels."""
    uvw = pts_cam @ np.asarray(K, np.float64).T
    return uvw[..., :2] / uvw[..., 2:3]


def mspd(R_est, t_est, R_gt, t_gt, K, pts, symmetries) -> float:
    """Maximum Symmetry-aware Projection Distance (BOP19), pixels.

    min over symmetries T of max over points of the 2D distance between the projections of the point in
    the estimated pose and in the pose T_gt T. K: (3, 3); pts: (P, 3); symmetries: (S, 4, 4).
    """
    pts = np.asarray(pts, np.float64)
    proj_est = _project(K, _transform(R_est, t_est, pts))
    R_s, t_s = _gt_sym_poses(R_gt, t_gt, symmetries)

    def per_sym(R, t):
        proj_gt = _project(K, np.einsum("sij,pj->spi", R, pts) + t[:, None, :])
        return np.linalg.norm(proj_est[None] - proj_gt, axis=2).max(axis=1)

    return _min_over_symmetries(per_sym, R_s, t_s, len(pts))


def depth_to_dist(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) z-depth -> (H, W) distance from the camera centre along each pixel's ray (0 stays 0).

    As bop_toolkit's ``misc.depth_im_to_dist_im_fast``: pixel (x, y) at integer coordinates.
    """
    depth = np.asarray(depth, np.float64)
    H, W = depth.shape
    K = np.asarray(K, np.float64)
    xs = (np.arange(W) - K[0, 2]) / K[0, 0]
    ys = (np.arange(H) - K[1, 2]) / K[1, 1]
    return depth * np.sqrt(1.0 + xs[None, :] ** 2 + ys[:, None] ** 2)


def _visib_mask(d_test: np.ndarray, d_model: np.ndarray, delta: float) -> np.ndarray:
    """BOP19 visibility: rendered surface present and not behind the test surface by more than delta;
    pixels with missing test depth (0) count as visible."""
    return (d_model > 0) & ((d_model - d_test <= delta) | (d_test == 0))


def vsd(
    depth_est, depth_gt, depth_test, K, delta, taus, diameter, normalized_by_diameter=True, cost_type="step"
) -> np.ndarray:
    """Visible Surface Discrepancy (Hodan et al. 2016/2018; BOP19 variant) from depth maps.

    depth_est, depth_gt: (H, W) z-depth in metres of the model rendered alone in the estimated and the
    ground-truth pose (0 = no surface), full image size; depth_test: (H, W) observed depth (0 = missing);
    K: (3, 3); delta: visibility tolerance in metres (BOP: 0.015); taus: (T,) misalignment tolerances,
    fractions of ``diameter`` when normalized_by_diameter (BOP19: 0.05..0.5), else metres; diameter: the
    object diameter in metres; cost_type: "step" (BOP, cost 1 where the distance >= tau) or "tlinear"
    (min(distance / tau, 1)).

    Depths are turned into distances along the pixel rays; the ground-truth visibility mask is
    ``_visib_mask(test, gt)``; the estimate's is ``_visib_mask(test, est)`` united with the gt-visible
    pixels where the estimate has a surface. Error per tau = (sum of costs on the intersection + pixels
    of the union outside it) / union size; an empty union gives 1 for every tau.
    -> (T,) float64 errors in [0, 1].
    """
    shapes = {np.shape(depth_est), np.shape(depth_gt), np.shape(depth_test)}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"vsd: depth maps must share one (H, W) shape, got {sorted(shapes)}")
    if cost_type not in ("step", "tlinear"):
        raise ValueError(f"vsd: unknown cost_type {cost_type!r} (use 'step' or 'tlinear')")
    taus = np.atleast_1d(np.asarray(taus, np.float64))
    dist_test = depth_to_dist(depth_test, K)
    dist_gt = depth_to_dist(depth_gt, K)
    dist_est = depth_to_dist(depth_est, K)

    visib_gt = _visib_mask(dist_test, dist_gt, delta)
    visib_est = _visib_mask(dist_test, dist_est, delta) | (visib_gt & (dist_est > 0))
    inter = visib_gt & visib_est
    n_union = int((visib_gt | visib_est).sum())
    if n_union == 0:
        return np.ones(len(taus))
    n_comp = n_union - int(inter.sum())

    dists = np.abs(dist_gt[inter] - dist_est[inter])
    if normalized_by_diameter:
        dists = dists / float(diameter)
    if cost_type == "step":
        costs = (dists[None, :] >= taus[:, None]).sum(axis=1)
    else:
        costs = np.minimum(dists[None, :] / taus[:, None], 1.0).sum(axis=1)
    return (costs + n_comp) / float(n_union)


def vsd_render(
    renderer, mesh_id, R_est, t_est, R_gt, t_gt, depth_test, K, delta, taus, diameter,
    normalized_by_diameter=True, cost_type="step",
) -> np.ndarray:
    """``vsd`` with the est / gt depth maps rendered at depth_test's size by a ``rgbtrack.render.Renderer``.

    renderer: has the object's mesh (metres) at index ``mesh_id`` (``set_meshes`` done; any object with
    ``render_poses``, so geometry needs no import of the render package); depth_test: (H, W)
    metres; other arguments as ``vsd``. -> (len(taus),) errors.
    """
    H, W = np.shape(depth_test)
    T = make_T(np.stack([R_est, R_gt]).astype(np.float64), np.stack([t_est, t_gt]).astype(np.float64).reshape(2, 3))
    depth_est, depth_gt = renderer.render_poses(mesh_id, T, K, W, H, rgb=False).depth
    return vsd(depth_est, depth_gt, depth_test, K, delta, taus, diameter, normalized_by_diameter, cost_type)
