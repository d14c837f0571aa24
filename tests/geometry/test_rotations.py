import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rgbtrack.geometry.rotations import (
    cluster_rotations,
    icosphere_views,
    rotation_grid,
    view_rotation,
)
from rgbtrack.geometry.se3 import inv_T, make_T, rotation_angle, transform_points
from rgbtrack.geometry.symmetry import symmetry_transforms

RZ_180 = np.diag([-1.0, -1.0, 1.0])


def _assert_rotations(R):
    np.testing.assert_allclose(R @ R.swapaxes(-1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def _pairwise_angles(R):
    a = rotation_angle(R[:, None], R[None])
    a[np.arange(len(R)), np.arange(len(R))] = np.inf
    return a


def test_icosphere_views_are_distinct_unit_vectors():
    v = icosphere_views(1)
    assert v.shape == (42, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), 1.0)
    cos = v @ v.T
    np.fill_diagonal(cos, -1)
    assert np.degrees(np.arccos(cos.max())) > 30.0  # neighbouring vertices are 31.7 deg apart
    assert icosphere_views(0).shape == (12, 3)


def test_view_rotation_looks_at_object_centre_with_object_up_up():
    d = np.concatenate([icosphere_views(1), [[0, 0, 3.0], [0.2, -0.1, 0.0]]])  # includes both poles
    R = view_rotation(d)
    _assert_rotations(R)
    d_unit = d / np.linalg.norm(d, axis=-1, keepdims=True)
    np.testing.assert_allclose(
        (R @ d_unit[..., None])[..., 0], np.broadcast_to([0, 0, -1.0], d.shape), atol=1e-12
    )
    # A camera at 0.7 m along d sees the object centre straight ahead at 0.7 m.
    T_cam_obj = inv_T(make_T(R.swapaxes(-1, -2), 0.7 * d_unit))
    np.testing.assert_allclose(
        transform_points(T_cam_obj, np.zeros((1, 3)))[:, 0], [[0, 0, 0.7]] * len(d), atol=1e-12
    )
    # Object +z maps to camera -y (image up) wherever it is not the viewing axis.
    off_pole = np.abs(d_unit[:, 2]) < 1 - 1e-6
    assert off_pole.sum() == len(d) - 3
    up_cam = R[off_pole] @ [0, 0, 1.0]
    assert np.all(up_cam[:, 1] < 0) and np.allclose(up_cam[:, 0], 0, atol=1e-12)


def test_rotation_grid_structure_and_coverage():
    grid = rotation_grid()
    assert grid.shape == (252, 3, 3)
    _assert_rotations(grid)
    assert np.degrees(_pairwise_angles(grid).min()) > 30.0
    # Entry (view v, in-plane k) is R_z(60 k deg) @ view rotation v.
    c, s = np.cos(np.radians(120)), np.sin(np.radians(120))
    np.testing.assert_allclose(
        grid[5 * 6 + 2], np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ grid[5 * 6], atol=1e-12
    )
    # Every rotation is within 35 deg of a grid rotation (measured covering radius 34.6 deg).
    R = Rotation.random(1000, rng=np.random.default_rng(5)).as_matrix()
    assert np.degrees(rotation_angle(R[:, None], grid[None]).min(1).max()) < 35.0


def test_cluster_without_symmetry_keeps_whole_grid_at_small_angle():
    grid = rotation_grid()
    np.testing.assert_array_equal(cluster_rotations(grid, np.eye(3)[None], np.radians(5.0)), np.arange(252))


def test_cluster_with_z_symmetry_collapses_and_is_a_valid_greedy_cover():
    grid = rotation_grid()
    sym = np.stack([np.eye(3), RZ_180])
    # The grid is closed under a half turn about object z, so twins merge even at 5 deg.
    assert len(cluster_rotations(grid, sym, np.radians(5.0))) == 126
    min_angle = np.radians(45.0)
    kept = cluster_rotations(grid, sym, min_angle)
    assert len(kept) == 36 <= len(cluster_rotations(grid, np.eye(3)[None], min_angle)) / 2
    dist = np.minimum(_pairwise_angles(grid), rotation_angle(grid[:, None], grid[None] @ RZ_180))
    np.fill_diagonal(dist, np.inf)
    assert dist[np.ix_(kept, kept)].min() >= min_angle
    dropped = np.setdiff1d(np.arange(252), kept)
    assert dist[np.ix_(dropped, kept)].min(1).max() < min_angle


def test_cluster_with_discretised_continuous_symmetry_is_fast():
    grid = rotation_grid()
    sym = symmetry_transforms([], [{"axis": [0, 0, 1.0], "offset": [0, 0, 0]}], np.radians(1.2))[:, :3, :3]
    assert len(sym) == 300
    start = time.perf_counter()
    kept = cluster_rotations(grid, sym, np.radians(30.0))
    assert time.perf_counter() - start < 1.0
    # Only the viewing direction relative to the axis and the in-plane angle are left: far fewer.
    assert 5 < len(kept) < 40
    assert kept[0] == 0 and np.all(np.diff(kept) > 0)


def test_bad_inputs_raise_readable_errors():
    with pytest.raises(ValueError, match=r"R must have shape \(N, 3, 3\), got \(252, 9\)"):
        cluster_rotations(np.zeros((252, 9)), np.eye(3)[None])
    with pytest.raises(ValueError, match=r"sym_R must have shape \(S, 3, 3\), got \(3, 3\)"):
        cluster_rotations(rotation_grid(), np.eye(3))
    with pytest.raises(ValueError, match="view_dirs must be non-zero"):
        view_rotation(np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"view_dirs must have shape \(\.\.\., 3\), got \(4, 2\)"):
        view_rotation(np.zeros((4, 2)))
