import numpy as np
import pytest

from rgbtrack.geometry.se3 import rotation_angle, transform_points
from rgbtrack.geometry.symmetry import symmetry_transforms

FLIP_X = np.diag([1.0, -1.0, -1.0, 1.0])  # half turn about x


def _assert_rigid(T):
    R = T[:, :3, :3]
    np.testing.assert_allclose(R @ R.swapaxes(-1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(T[:, 3], np.broadcast_to([0, 0, 0, 1.0], (len(T), 4)))


def test_no_symmetry_is_identity_only():
    np.testing.assert_array_equal(symmetry_transforms([], []), np.eye(4)[None])


def test_discrete_only_keeps_identity_first():
    S = symmetry_transforms([FLIP_X], [])
    np.testing.assert_array_equal(S, np.stack([np.eye(4), FLIP_X]))


def test_continuous_symmetry_fixes_its_axis_and_steps_evenly():
    offset = np.array([0.01, -0.02, 0.0])
    axis = np.array([1.0, 1.0, 2.0])
    S = symmetry_transforms([], [{"axis": axis, "offset": offset}], np.radians(7.0))
    n_steps = int(np.ceil(360 / 7.0))  # 52 steps of 6.92 deg
    assert S.shape == (n_steps, 4, 4)
    _assert_rigid(S)
    np.testing.assert_array_equal(S[0], np.eye(4))
    on_axis = offset + np.linspace(-0.1, 0.1, 5)[:, None] * axis
    np.testing.assert_allclose(
        transform_points(S, on_axis), np.broadcast_to(on_axis, (n_steps, 5, 3)), atol=1e-12
    )
    angles = np.sort(rotation_angle(np.eye(3), S[:, :3, :3]))
    step = 2 * np.pi / n_steps
    assert step <= np.radians(7.0)
    np.testing.assert_allclose(angles[1::2], step * np.arange(1, n_steps // 2 + 1), atol=1e-9)


def test_discrete_and_continuous_combine_onto_a_cylinder():
    # Cylinder of radius 0.03 m and height 0.1 m along z, centred at c: continuous z and a flip about x.
    c = np.array([0.0, 0.0, 0.05])
    flip = FLIP_X.copy()
    flip[:3, 3] = c - FLIP_X[:3, :3] @ c  # half turn about the x axis through c
    S = symmetry_transforms([flip], [{"axis": [0, 0, 1.0], "offset": c}], np.radians(10.0))
    assert S.shape == (2 * 36, 4, 4)
    _assert_rigid(S)
    # The pure flip is in the set (continuous identity times discrete flip).
    assert np.any(np.all(np.isclose(S, flip, atol=1e-12), axis=(-2, -1)))
    rng = np.random.default_rng(0)
    phi, h = rng.uniform(0, 2 * np.pi, 50), rng.uniform(-0.05, 0.05, 50)
    surface = c + np.stack([0.03 * np.cos(phi), 0.03 * np.sin(phi), h], -1)
    moved = transform_points(S, surface) - c
    np.testing.assert_allclose(np.linalg.norm(moved[..., :2], axis=-1), 0.03, atol=1e-12)
    assert np.abs(moved[..., 2]).max() <= 0.05 + 1e-12


def test_bad_inputs_raise_readable_errors():
    with pytest.raises(ValueError, match=r"discrete symmetry must have shape \(4, 4\), got \(3, 3\)"):
        symmetry_transforms([np.eye(3)], [])
    with pytest.raises(ValueError, match="axis must be a non-zero vector"):
        symmetry_transforms([], [{"axis": [0, 0, 0], "offset": [0, 0, 0]}])
    with pytest.raises(ValueError, match=r"symmetry offset must have shape \(3,\), got \(2,\)"):
        symmetry_transforms([], [{"axis": [0, 0, 1], "offset": [0, 0]}])
    with pytest.raises(ValueError, match="max_step_rad must be positive"):
        symmetry_transforms([], [], 0.0)
