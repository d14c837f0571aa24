import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rgbtrack.geometry.se3 import make_T
from rgbtrack.infer.kalman import PoseKalman


def _pose(rotvec_or_R, t):
    R = rotvec_or_R if isinstance(rotvec_or_R, Rotation) else Rotation.from_rotvec(rotvec_or_R)
    return make_T(R.as_matrix(), np.asarray(t, np.float64))


def _position_std(kf):
    """(3,) std of the filter's translation estimate, m per axis, from its covariance."""
    return np.sqrt(np.diag(kf._P)[:3])


def _rot_err_deg(T_a, T_b):
    return np.degrees(Rotation.from_matrix(T_a[:3, :3] @ T_b[:3, :3].T).magnitude())


def _constant_motion(n, v, w, R0=None, t0=(0.05, -0.02, 0.6)):
    """Poses T_k with t = t0 + k v and R = exp(k w) R0 (camera-frame angular velocity on the left)."""
    R0 = Rotation.from_rotvec([0.3, -0.2, 0.1]) if R0 is None else R0
    return [_pose(Rotation.from_rotvec(k * np.asarray(w)) * R0, np.asarray(t0) + k * np.asarray(v)) for k in range(n)]


def test_constant_velocity_predicted_one_step_ahead():
    poses = _constant_motion(31, v=[0.003, -0.002, 0.004], w=[0.01, 0.02, -0.015])
    kf = PoseKalman.from_config()
    kf.reset(poses[0])
    for T in poses[1:30]:
        kf.predict()
        kf.update(T)
    T_pred = kf.predict()
    assert np.linalg.norm(T_pred[:3, 3] - poses[30][:3, 3]) < 1e-3
    assert _rot_err_deg(T_pred, poses[30]) < 0.5
    v, w = kf.velocity
    np.testing.assert_allclose(v, [0.003, -0.002, 0.004], atol=2e-4)
    np.testing.assert_allclose(w, [0.01, 0.02, -0.015], atol=2e-3)


def test_rotation_through_more_than_half_a_turn_does_not_wrap():
    # 0.12 rad/frame over 60 frames is about 410 degrees, well past the rotation-vector wrap at pi.
    w = 0.12 * np.array([0.0, 0.6, 0.8])
    poses = _constant_motion(61, v=[0.0, 0.0, 0.0], w=w)
    kf = PoseKalman.from_config()
    kf.reset(poses[0])
    errs = []
    for T in poses[1:]:
        T_pred = kf.predict()
        errs.append(_rot_err_deg(T_pred, T))
        kf.update(T)
    assert max(errs[20:]) < 0.5
    np.testing.assert_allclose(kf.velocity[1], w, atol=2e-3)


def test_predict_without_updates_grows_the_covariance():
    kf = PoseKalman.from_config(r_depth_rel=None)
    kf.reset(_pose([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]))
    covs = [kf._P.copy()]
    for _ in range(10):
        kf.predict()
        covs.append(kf._P.copy())
    for P in covs:
        np.testing.assert_allclose(P, P.T, atol=1e-15)
        assert np.linalg.eigvalsh(P).min() > 0
    var_t = np.array([np.diag(P)[:3] for P in covs])  # (11, 3) position variances
    assert np.all(np.diff(var_t, axis=0) > 0)
    # From rest, after k frames: r^2 + (k p0_vel)^2 + the white acceleration of frame j carried k - j frames,
    # q^2 sum_{m<k} (m + 1/2)^2.
    k = np.arange(11)[:, None].repeat(3, axis=1)
    q_sum = kf.q_trans**2 * ((k - 1) * k * (2 * k - 1) / 6 + k * (k - 1) / 2 + k / 4)
    np.testing.assert_allclose(var_t, kf.r_trans**2 + (k * kf.p0_vel) ** 2 + q_sum, rtol=1e-12)
    # With no velocity the prediction of a reset filter stays put.
    np.testing.assert_allclose(kf.pose[:3, 3], [0.0, 0.0, 1.0])


@pytest.mark.parametrize("q_trans, q_rot, max_ratio", [(0.005, 0.03, 0.9), (0.001, 0.005, 0.75)])
def test_noisy_measurements_are_smoothed(q_trans, q_rot, max_ratio):
    # Default process noise allows brisk hand motion and so smooths less than a filter tuned for slow motion.
    rng = np.random.default_rng(0)
    sigma_t, sigma_r = 0.005, 0.05
    poses = _constant_motion(300, v=[0.002, 0.0, -0.001], w=[0.0, 0.01, 0.0])
    kf = PoseKalman.from_config(q_trans=q_trans, q_rot=q_rot, r_trans=sigma_t, r_rot=sigma_r, r_depth_rel=None)
    kf.reset(poses[0])
    err_t, err_r, raw_t, raw_r = [], [], [], []
    for T in poses[1:]:
        T_meas = _pose(
            Rotation.from_rotvec(rng.normal(0, sigma_r, 3)) * Rotation.from_matrix(T[:3, :3]),
            T[:3, 3] + rng.normal(0, sigma_t, 3),
        )
        kf.predict()
        T_f = kf.update(T_meas)
        err_t.append(T_f[:3, 3] - T[:3, 3])
        err_r.append(Rotation.from_matrix(T_f[:3, :3] @ T[:3, :3].T).as_rotvec())
        raw_t.append(T_meas[:3, 3] - T[:3, 3])
        raw_r.append(Rotation.from_matrix(T_meas[:3, :3] @ T[:3, :3].T).as_rotvec())
    burn = 30
    filt_t, filt_r = np.std(err_t[burn:], axis=0), np.std(err_r[burn:], axis=0)
    meas_t, meas_r = np.std(raw_t[burn:], axis=0), np.std(raw_r[burn:], axis=0)
    assert np.all(filt_t < max_ratio * meas_t)
    assert np.all(filt_r < max_ratio * meas_r)
    # The filter's own uncertainty matches the error it makes.
    np.testing.assert_allclose(filt_t, _position_std(kf), rtol=0.25)


def test_per_call_noise_sets_the_pull_of_a_measurement():
    T0 = _pose([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    T_meas = _pose([0.0, 0.0, 0.1], [0.02, 0.0, 1.0])
    moves = []
    for r_trans, r_rot in [(0.001, 0.01), (None, None), (0.1, 1.0)]:
        kf = PoseKalman.from_config()
        kf.reset(T0)
        kf.predict()
        T_f = kf.update(T_meas, r_trans=r_trans, r_rot=r_rot)
        moves.append((T_f[0, 3], _rot_err_deg(T_f, T0)))
    moves = np.array(moves)
    assert np.all(np.diff(moves, axis=0) < 0)  # noisier measurement, smaller step towards it


def test_errors_before_reset_and_on_bad_input():
    kf = PoseKalman.from_config()
    assert not kf.initialized
    with pytest.raises(RuntimeError, match="reset"):
        kf.predict()
    with pytest.raises(RuntimeError, match="reset"):
        kf.update(np.eye(4))
    with pytest.raises(RuntimeError, match="reset"):
        _ = kf.pose
    kf.reset(np.eye(4))
    assert kf.initialized
    with pytest.raises(ValueError, match="shape"):
        kf.update(np.eye(3))
    with pytest.raises(ValueError, match="positive"):
        kf.update(np.eye(4), r_trans=0.0)
    with pytest.raises(ValueError, match="q_trans"):
        PoseKalman.from_config(q_trans=-1.0)


def test_damped_depth_velocity_stops_extrapolating_z_but_not_x():
    kf = PoseKalman.from_config()
    kf.reset(make_T(np.eye(3), np.array([0.0, 0.0, 0.5])))
    for i in range(1, 8):  # moving away and to the right, 1 cm per frame each
        kf.predict()
        kf.update(make_T(np.eye(3), np.array([0.01 * i, 0.0, 0.5 + 0.01 * i])))
    v0, _ = kf.velocity
    var0 = np.diag(kf._P)[3:6].copy()
    kf.damp_velocity((1.0, 1.0, 0.5))
    v1, _ = kf.velocity
    np.testing.assert_allclose(v1, v0 * [1, 1, 0.5])
    np.testing.assert_allclose(np.diag(kf._P)[3:6], var0 * [1, 1, 0.25])
    z = []
    for _ in range(10):  # coasting: 0.5 + 0.25 + ... of the velocity, under twice its one-frame step
        z.append(kf.predict()[2, 3])
        kf.damp_velocity((1.0, 1.0, 0.5))
    assert z[-1] - z[0] < 2 * v0[2]


def test_depth_is_trusted_less_than_where_the_object_is_seen():
    """With r_depth_rel, a measurement that moves the object along its viewing ray pulls the estimate less
    than one that moves it across by as much; the isotropic filter pulls both alike."""
    t0 = np.array([0.1, 0.0, 0.5])
    ray = t0 / np.linalg.norm(t0)
    across = np.cross(ray, [0.0, 1.0, 0.0])
    pulls = {}
    for r_depth_rel in (None, 0.04):
        kf = PoseKalman.from_config(r_depth_rel=r_depth_rel)
        for name, d in (("along", ray), ("across", across)):
            kf.reset(make_T(np.eye(3), t0))
            kf.predict()
            T_f = kf.update(make_T(np.eye(3), t0 + 0.01 * d))
            pulls[r_depth_rel, name] = float((T_f[:3, 3] - t0) @ d) / 0.01
    assert pulls[None, "along"] == pytest.approx(pulls[None, "across"])
    assert pulls[0.04, "along"] < 0.7 * pulls[0.04, "across"]
    np.testing.assert_allclose(PoseKalman.from_config(r_depth_rel=0.04).translation_cov(t0) @ ray,
                               (0.04 * np.linalg.norm(t0)) ** 2 * ray)


def test_a_range_measurement_moves_the_object_along_its_ray_only():
    kf = PoseKalman.from_config()
    t0 = np.array([0.1, -0.05, 0.5])
    kf.reset(make_T(np.eye(3), t0))
    kf.predict()
    d0 = np.linalg.norm(t0)
    T_f = kf.update_range(1.2 * d0, std=1e-4)  # a near-exact cue: the object is 20 % farther
    t = T_f[:3, 3]
    np.testing.assert_allclose(t[:2] / t[2], t0[:2] / t0[2], atol=1e-9)  # seen where it was
    assert np.linalg.norm(t) == pytest.approx(1.2 * d0, rel=1e-3)
    kf.reset(make_T(np.eye(3), t0))
    kf.predict()
    half = np.linalg.norm(kf.update_range(1.2 * d0, std=0.04 * d0)[:3, 3])
    assert d0 < half < 1.2 * d0  # a cue as noisy as the measurement itself moves it part of the way
    with pytest.raises(ValueError, match="range"):
        kf.update_range(-1.0, 0.01)
    with pytest.raises(ValueError, match="r_depth_rel"):
        PoseKalman.from_config(r_depth_rel=0.0)
