"""Which rotation hypotheses registration searches per object: the grid thinned by the object's symmetries."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rgbtrack.errors import ConfigError
from rgbtrack.geometry.rotations import cluster_rotations, rotation_grid
from rgbtrack.geometry.se3 import make_T, rotation_angle
from rgbtrack.geometry.symmetry import symmetry_transforms
from rgbtrack.infer.estimator import Observation
from rgbtrack.infer.register import RegisterSettings, Registrar

RZ_180 = make_T(np.diag([-1.0, -1.0, 1.0]), np.array([0.0, 0.01, 0.0]))  # a half turn about z, off centre


class _Objects(list):
    """The estimator's object list, counting reads of each object's symmetries."""

    def __init__(self, symmetries):
        super().__init__(SimpleNamespace(symmetries=s) for s in symmetries)
        self.reads = 0

    def __getitem__(self, i):
        self.reads += 1
        return super().__getitem__(i)


class _FakeEstimator:
    """No networks: refine leaves the hypotheses, score prefers the first, every silhouette matches the mask
    (and every view of the template bank has the same area)."""

    def __init__(self, symmetries):
        self.objects = _Objects(symmetries)
        self.refined: list[np.ndarray] = []

    def refine(self, obs, obj, T, iterations):
        self.refined.append(np.array(T))
        return np.array(T)

    def score(self, obs, obj, T):
        return -np.arange(len(T), dtype=np.float64)

    def silhouettes(self, obs, obj, T):
        return SimpleNamespace(area=np.full(len(T), float(obs.mask.sum())))

    def contour_model(self, obj, views, points):
        return SimpleNamespace(area_1m=lambda R: np.full(len(R), 0.01))


def _symmetries():
    return [np.eye(4)[None], np.stack([np.eye(4), RZ_180]),
            symmetry_transforms([], [{"axis": [0, 0, 1.0], "offset": [0, 0, 0]}], np.radians(10.0))]


def test_asymmetric_objects_keep_the_whole_grid():
    reg = Registrar(_FakeEstimator(_symmetries()))
    grid = reg.grid(0)
    assert grid is reg.R_grid
    np.testing.assert_array_equal(grid, rotation_grid())
    coarse = rotation_grid()[::6]
    assert Registrar(_FakeEstimator(_symmetries()), R_grid=coarse).grid(0).shape == (42, 3, 3)


@pytest.mark.parametrize(("views", "inplane", "n"), [(1, 6, 252), (1, 3, 126), (0, 6, 72), (0, 3, 36)])
def test_the_settings_choose_the_grid(views, inplane, n):
    reg = Registrar(_FakeEstimator(_symmetries()), RegisterSettings.from_config(views=views, inplane=inplane))
    np.testing.assert_array_equal(reg.grid(0), rotation_grid(views, inplane))
    assert len(reg.grid(0)) == n
    with pytest.raises(ConfigError, match="views must be 0, 1 or 2 and inplane >= 1"):
        RegisterSettings.from_config(views=3)


def test_symmetric_objects_search_the_grid_thinned_by_their_symmetries():
    est = _FakeEstimator(_symmetries())
    reg = Registrar(est)
    full = rotation_grid()
    for obj, sym in enumerate(_symmetries()[1:], start=1):
        kept = cluster_rotations(full, sym[:, :3, :3])
        np.testing.assert_array_equal(reg.grid(obj), full[kept])
        assert len(kept) < len(full)
    # a half turn: no two kept rotations are within 30 deg up to it, every dropped one is near a kept one
    grid = reg.grid(1)
    R_z = RZ_180[:3, :3]
    dist = np.minimum(rotation_angle(full[:, None], grid[None]), rotation_angle(full[:, None], grid[None] @ R_z))
    assert np.all(dist.min(1) < np.radians(30.0))
    self_dist = np.minimum(rotation_angle(grid[:, None], grid[None]), rotation_angle(grid[:, None], grid[None] @ R_z))
    np.fill_diagonal(self_dist, np.inf)
    assert self_dist.min() >= np.radians(30.0)
    # continuous symmetry about z: only the view elevation and the in-plane angle are left
    assert len(reg.grid(2)) < len(grid)


def test_the_thinned_grid_is_computed_once_per_object():
    est = _FakeEstimator(_symmetries())
    reg = Registrar(est)
    first = reg.grid(1)
    reads = est.objects.reads
    assert reg.grid(1) is first and est.objects.reads == reads
    assert len(reg.grid(2)) != len(first)


@pytest.mark.parametrize("method", ["area_search", "binary_search"])
def test_every_search_starts_from_the_objects_grid(method):
    est = _FakeEstimator(_symmetries())
    reg = Registrar(est, RegisterSettings.from_config(max_rounds=1))
    rgb = np.zeros((48, 64, 3), np.uint8)
    mask = np.zeros((48, 64), bool)
    mask[20:28, 30:40] = True
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    obs = Observation(rgb, K, mask=mask)
    for obj in (0, 1):
        est.refined.clear()
        res = reg(obs, obj, method)
        np.testing.assert_array_equal(est.refined[0][:, :3, :3], reg.grid(obj))
        assert res.T_cam_obj.shape == (4, 4)
    assert len(reg.grid(1)) < len(reg.grid(0))
