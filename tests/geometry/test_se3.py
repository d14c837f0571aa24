import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rgbtrack.geometry.se3 import (
    axis_angle_to_matrix,
    inv_T,
    make_T,
    matrix_to_axis_angle,
    rotation_6d_to_matrix,
    rotation_angle,
    transform_points,
)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def _random_T(rng, n):
    return make_T(Rotation.random(n, rng=rng).as_matrix(), rng.normal(size=(n, 3)))


def test_make_T_layout_and_broadcast():
    R = axis_angle_to_matrix(np.array([[0.0, 0.0, np.pi / 2], [np.pi, 0.0, 0.0]]))
    T = make_T(R, np.array([0.1, 0.2, 0.3]))  # one t shared by both rotations
    assert T.shape == (2, 4, 4)
    np.testing.assert_allclose(T[:, 3], [[0, 0, 0, 1]] * 2)
    np.testing.assert_allclose(T[:, :3, 3], [[0.1, 0.2, 0.3]] * 2)
    np.testing.assert_allclose(T[0, :3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_transform_points_known_values():
    # 90 deg about z then +1 m along x: x -> y -> (1, 1, 0).
    T = make_T(axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2])), np.array([1.0, 0.0, 0.0]))
    out = transform_points(T, np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 2.0]]))
    np.testing.assert_allclose(out, [[1.0, 1.0, 0.0], [1.0, 0.0, 2.0]], atol=1e-12)


def test_inv_T_round_trip_numpy_and_torch(rng):
    T = _random_T(rng, 8)
    np.testing.assert_allclose(T @ inv_T(T), np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(inv_T(T), np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(inv_T(torch.from_numpy(T)).numpy(), inv_T(T), atol=1e-12)

    pts = rng.normal(size=(8, 20, 3))
    back = transform_points(inv_T(T), transform_points(T, pts))
    np.testing.assert_allclose(back, pts, atol=1e-12)
    out_t = transform_points(torch.from_numpy(T), torch.from_numpy(pts))
    np.testing.assert_allclose(out_t.numpy(), transform_points(T, pts), atol=1e-12)


def test_transform_points_broadcasts_batch_of_poses_over_one_point_set(rng):
    T = _random_T(rng, 4)
    pts = rng.normal(size=(10, 3))
    out = transform_points(T, pts)
    assert out.shape == (4, 10, 3)
    np.testing.assert_allclose(out[2], pts @ T[2, :3, :3].T + T[2, :3, 3], atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-7, 0.3, 2.0, np.pi - 1e-6, np.pi])
def test_rotation_angle_known(angle, rng):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R_a = Rotation.random(rng=rng).as_matrix()
    R_b = R_a @ axis_angle_to_matrix(angle * axis)
    assert rotation_angle(R_a, R_b) == pytest.approx(angle, abs=1e-9, rel=1e-6)
    got_t = rotation_angle(torch.from_numpy(R_a), torch.from_numpy(R_b))
    assert float(got_t) == pytest.approx(angle, abs=1e-9, rel=1e-6)


def test_rotation_angle_small_angle_in_float32():
    # arccos(trace) would return 0 here in float32; 1e-3 rad is 0.057 deg.
    R = axis_angle_to_matrix(torch.tensor([[1e-3, 0.0, 0.0]], dtype=torch.float32))
    got = rotation_angle(torch.eye(3)[None], R)
    assert got.dtype == torch.float32
    assert float(got[0]) == pytest.approx(1e-3, rel=1e-3)


def test_axis_angle_round_trip_and_numpy_torch_agree(rng):
    axes = rng.normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    rotvec = (axes * rng.uniform(0.01, np.pi - 0.01, size=(50, 1))).reshape(5, 10, 3)
    R = axis_angle_to_matrix(rotvec)
    assert R.shape == (5, 10, 3, 3)
    np.testing.assert_allclose(matrix_to_axis_angle(R), rotvec, atol=1e-10)
    R_t = axis_angle_to_matrix(torch.from_numpy(rotvec))
    np.testing.assert_allclose(R_t.numpy(), R, atol=1e-10)
    np.testing.assert_allclose(matrix_to_axis_angle(R_t).numpy(), rotvec, atol=1e-7)
    # Right-hand rule: +90 deg about z sends x to y.
    np.testing.assert_allclose(
        axis_angle_to_matrix(np.array([0, 0, np.pi / 2])) @ [1, 0, 0], [0, 1, 0], atol=1e-12
    )


def test_rotation_6d_gives_rotations_and_inverts_on_rows(rng):
    x = torch.from_numpy(rng.normal(size=(7, 6)))
    R = rotation_6d_to_matrix(x)
    np.testing.assert_allclose(
        (R @ R.transpose(-1, -2)).numpy(), np.broadcast_to(np.eye(3), (7, 3, 3)), atol=1e-12
    )
    np.testing.assert_allclose(torch.linalg.det(R).numpy(), np.ones(7), atol=1e-12)
    R0 = torch.from_numpy(Rotation.random(7, rng=rng).as_matrix())
    np.testing.assert_allclose(
        rotation_6d_to_matrix(R0[:, :2, :].reshape(7, 6)).numpy(), R0.numpy(), atol=1e-12
    )


def test_rotation_6d_is_differentiable():
    x = torch.tensor([[1.0, 0.2, 0.1, 0.3, 1.0, -0.2]], requires_grad=True)
    rotation_6d_to_matrix(x)[..., 0, 1].sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_bad_shapes_raise_readable_errors():
    with pytest.raises(ValueError, match=r"R must have shape \(\.\.\., 3, 3\), got \(4, 4\)"):
        make_T(np.eye(4), np.zeros(3))
    with pytest.raises(ValueError, match=r"t must have shape \(\.\.\., 3\), got \(4,\)"):
        make_T(np.eye(3), np.zeros(4))
    with pytest.raises(ValueError, match=r"pts must have shape \(\.\.\., N, 3\), got \(3,\)"):
        transform_points(np.eye(4), np.zeros(3))
    with pytest.raises(ValueError, match=r"T must have shape"):
        inv_T(torch.eye(3))
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 6\)"):
        rotation_6d_to_matrix(torch.zeros(2, 9))
