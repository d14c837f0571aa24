"""Pose errors and scores against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from rgbtrack.eval.metrics import (
    BOP19_MSPD_THRESHOLDS_PX,
    BOP19_THRESHOLDS,
    BOP19_VSD_TAUS,
    ar_mspd,
    ar_mssd,
    ar_vsd,
    auc,
    auc_vocap,
    bop19_ar,
    recall,
)
from rgbtrack.geometry.pose_error import add, adds, adi, mspd, mssd, re, te, vsd, vsd_render
from rgbtrack.geometry.symmetry import symmetry_transforms

I3 = np.eye(3)
# Corners of a cube of side 0.1 m, centred on the object origin.
CUBE = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (-0.05, 0.05)])
# Corners of a square of side 0.1 m in the object's z = 0 plane.
SQUARE = np.array([[0.05, 0.05, 0.0], [-0.05, 0.05, 0.0], [-0.05, -0.05, 0.0], [0.05, -0.05, 0.0]])
RZ90 = Rotation.from_euler("z", 90, degrees=True).as_matrix()
# The square's 4-fold symmetry about z: identity, 90, 180, 270 deg.
SQUARE_SYMS = symmetry_transforms(
    [np.block([[Rotation.from_euler("z", a, degrees=True).as_matrix(), np.zeros((3, 1))], [np.zeros((1, 3)), 1]])
     for a in (90, 180, 270)],
    [],
)
ID_SYM = np.eye(4)[None]
K500 = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


# ---------------------------------------------------------------------------------------------- pose errors


def test_shift_1cm():
    t_gt, t_est = np.zeros(3), np.array([0.01, 0, 0])
    assert add(I3, t_est, I3, t_gt, CUBE) == pytest.approx(0.01)
    # every shifted corner is 0.01 from its own corner and >= 0.09 from the others
    assert adds(I3, t_est, I3, t_gt, CUBE) == pytest.approx(0.01)
    assert adi is adds
    assert te(t_est, t_gt) == pytest.approx(0.01)
    assert re(I3, I3) == pytest.approx(0.0, abs=1e-12)
    assert mssd(I3, t_est, I3, t_gt, CUBE, ID_SYM) == pytest.approx(0.01)
    assert mssd(I3, t_est, I3, t_gt, CUBE, None) == pytest.approx(0.01)


def test_square_rotated_90():
    # Rz(90) sends each corner to the next one: (0.05, 0.05) -> (-0.05, 0.05), a side of the square, so every
    # point moves 0.1 m: ADD = 0.1, and MSSD without symmetries = max = 0.1. The point set maps onto itself,
    # so ADD-S = 0, and with the 90-deg symmetry in the group MSSD = 0.
    t = np.array([0.0, 0.0, 1.0])
    assert add(RZ90, t, I3, t, SQUARE) == pytest.approx(0.1)
    assert adds(RZ90, t, I3, t, SQUARE) == pytest.approx(0.0, abs=1e-12)
    assert mssd(RZ90, t, I3, t, SQUARE, ID_SYM) == pytest.approx(0.1)
    assert mssd(RZ90, t, I3, t, SQUARE, SQUARE_SYMS) == pytest.approx(0.0, abs=1e-12)
    # 180 deg only is not enough: the estimate is still 90 deg off every member of {I, Rz180}
    assert mssd(RZ90, t, I3, t, SQUARE, SQUARE_SYMS[[0, 2]]) == pytest.approx(0.1)
    # MSPD at 1 m, f = 500: 0.1 m in the z = 1 plane is 50 px
    assert mspd(RZ90, t, I3, t, K500, SQUARE, ID_SYM) == pytest.approx(50.0)
    assert mspd(RZ90, t, I3, t, K500, SQUARE, SQUARE_SYMS) == pytest.approx(0.0, abs=1e-9)
    assert re(RZ90, I3) == pytest.approx(90.0)


def test_mspd_shift_at_1m():
    # a 0.01 m shift parallel to the image plane at depth 1 m with f = 500 moves every pixel by 500 * 0.01 = 5
    t_gt = np.array([0.0, 0.0, 1.0])
    t_est = t_gt + [0.01, 0, 0]
    assert mspd(I3, t_est, I3, t_gt, K500, SQUARE, ID_SYM) == pytest.approx(5.0)
    assert mspd(I3, t_est, I3, t_gt, K500, SQUARE, SQUARE_SYMS) == pytest.approx(5.0)


def test_re_degrees():
    R = Rotation.from_rotvec(np.radians(30) * np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5]))
    R_gt = Rotation.from_euler("xyz", [10, -20, 35], degrees=True)
    assert re((R * R_gt).as_matrix(), R_gt.as_matrix()) == pytest.approx(30.0, abs=1e-9)
    assert re(Rotation.from_euler("y", 180, degrees=True).as_matrix(), I3) == pytest.approx(180.0)
    assert re(Rotation.from_euler("x", 1e-6, degrees=True).as_matrix(), I3) == pytest.approx(1e-6, rel=1e-6)


def test_mssd_continuous_symmetry_with_offset():
    # A square centred at (0.1, 0, 0) in the object frame, symmetric about the z axis through that point
    # (metres). The estimate is the gt pose composed with a 45-deg turn about that axis: MSSD = 0
    # (45 is a multiple of the 5-deg discretisation), and without symmetries it is the chord of 45 deg on
    # the corner radius 0.05 * sqrt(2): 2 * r * sin(22.5 deg).
    c = np.array([0.1, 0.0, 0.0])
    pts = SQUARE + c
    syms = symmetry_transforms([], [{"axis": [0, 0, 1], "offset": c}])
    R_gt = Rotation.from_euler("xyz", [20, 30, -40], degrees=True).as_matrix()
    t_gt = np.array([0.05, -0.02, 0.8])
    R45 = Rotation.from_euler("z", 45, degrees=True).as_matrix()
    R_est, t_est = R_gt @ R45, R_gt @ (c - R45 @ c) + t_gt
    assert mssd(R_est, t_est, R_gt, t_gt, pts, syms) == pytest.approx(0.0, abs=1e-9)
    chord = 2 * 0.05 * np.sqrt(2) * np.sin(np.radians(22.5))
    assert mssd(R_est, t_est, R_gt, t_gt, pts, ID_SYM) == pytest.approx(chord)


# ------------------------------------------------------------------------------------------------------ VSD

# 4x4 maps; a very long focal length makes distances along the rays equal depths to ~1e-12.
KV = np.array([[1e6, 0, 1.5], [0, 1e6, 1.5], [0, 0, 1]])
DIAM = 0.1
DELTA = 0.015


def _cols(cols, depth=1.0):
    d = np.zeros((4, 4))
    d[:, cols] = depth
    return d


def test_vsd_identical_is_zero():
    gt = _cols([0, 1, 2])
    np.testing.assert_allclose(vsd(gt, gt, gt, KV, DELTA, BOP19_VSD_TAUS, DIAM), 0.0, atol=1e-12)
    # missing test depth counts as visible (BOP19): still 0
    np.testing.assert_allclose(vsd(gt, gt, np.zeros((4, 4)), KV, DELTA, BOP19_VSD_TAUS, DIAM), 0.0, atol=1e-12)


def test_vsd_disjoint_is_one():
    gt, est = _cols([0, 1]), _cols([2, 3])
    np.testing.assert_allclose(vsd(est, gt, gt, KV, DELTA, BOP19_VSD_TAUS, DIAM), 1.0)
    # an empty union (nothing rendered) is an error of 1 too
    z = np.zeros((4, 4))
    np.testing.assert_allclose(vsd(z, z, gt, KV, DELTA, [0.1, 0.2], DIAM), 1.0)


def test_vsd_half_overlap():
    # gt on columns 0-1, est on columns 1-2, same depth, test depth = gt (0 elsewhere). Both visible
    # everywhere they are rendered (column 2: test depth missing). Intersection: column 1 (4 px, distance 0);
    # union: columns 0-2 (12 px) -> error = (0 + 8) / 12 = 2/3 for every tau.
    gt, est = _cols([0, 1]), _cols([1, 2])
    np.testing.assert_allclose(vsd(est, gt, gt, KV, DELTA, BOP19_VSD_TAUS, DIAM), 2 / 3)


def test_vsd_depth_offset_and_taus():
    # est = gt support, 0.0275 m farther: 0.275 diameters. The estimate fails its own visibility test
    # (0.0275 > delta behind the test surface) but is kept where the gt is visible. Step cost: 1 for
    # tau <= 0.275, 0 above; tlinear: min(0.275 / tau, 1).
    gt = _cols([0, 1, 2, 3])
    est = gt + 0.0275
    e = vsd(est, gt, gt, KV, DELTA, BOP19_VSD_TAUS, DIAM)
    np.testing.assert_allclose(e, (BOP19_VSD_TAUS < 0.275).astype(float), atol=1e-9)
    e_lin = vsd(est, gt, gt, KV, DELTA, BOP19_VSD_TAUS, DIAM, cost_type="tlinear")
    np.testing.assert_allclose(e_lin, np.minimum(0.275 / BOP19_VSD_TAUS, 1.0), rtol=1e-9)
    # taus in metres when not normalised by the diameter
    np.testing.assert_allclose(vsd(est, gt, gt, KV, DELTA, [0.02, 0.03], DIAM, normalized_by_diameter=False), [1, 0])


def test_vsd_occluded_pixels_are_ignored():
    # gt == est on all 16 px, but an occluder 0.5 m in front hides columns 0-1: only columns 2-3 are
    # visible for both, where they agree -> 0. An estimate 0.0275 m off scores 1 on the visible part only,
    # which is all of the union -> 1 at tau = 0.05.
    gt = _cols([0, 1, 2, 3])
    test = gt.copy()
    test[:, :2] = 0.5
    assert vsd(gt, gt, test, KV, DELTA, [0.05], DIAM)[0] == pytest.approx(0.0, abs=1e-12)
    assert vsd(gt + 0.0275, gt, test, KV, DELTA, [0.05], DIAM)[0] == pytest.approx(1.0)


def test_vsd_rejects_mismatched_shapes():
    with pytest.raises(ValueError):
        vsd(np.zeros((4, 4)), np.zeros((4, 5)), np.zeros((4, 4)), KV, DELTA, [0.1], DIAM)


@pytest.fixture(scope="module")
def box_renderer():
    from rgbtrack.render import make_renderer

    r = make_renderer("mujoco")
    r.set_meshes([trimesh.creation.box((0.1, 0.1, 0.1))])
    yield r
    r.close()


def test_vsd_render(box_renderer):
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 31.5], [0, 0, 1]])
    R = Rotation.from_euler("xyz", [20, -30, 10], degrees=True).as_matrix()
    t = np.array([0.0, 0.0, 0.5])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    depth_test = box_renderer.render_poses(0, T[None], K, 64, 64).depth[0]
    assert (depth_test > 0).sum() > 100
    diameter = 0.1 * np.sqrt(3)
    e = vsd_render(box_renderer, 0, R, t, R, t, depth_test, K, DELTA, BOP19_VSD_TAUS, diameter)
    assert e.shape == (len(BOP19_VSD_TAUS),)
    np.testing.assert_allclose(e, 0.0, atol=1e-9)
    # 0.2 m farther: the estimate hides behind the observed surface and is 0.2 / 0.173 > 0.5 diameters off
    e = vsd_render(box_renderer, 0, R, t + [0, 0, 0.2], R, t, depth_test, K, DELTA, BOP19_VSD_TAUS, diameter)
    np.testing.assert_allclose(e, 1.0)


# ---------------------------------------------------------------------------------------------- AUC curves


def test_auc_trapezoid():
    assert auc(np.zeros(5)) == pytest.approx(1.0)  # 0 <= 0: correct from the first threshold
    assert auc(np.full(5, 0.2)) == 0.0
    # errors of exactly 0.1 are correct only at the last threshold: half a 1 mm trapezoid of 0.1 m
    assert auc(np.full(5, 0.1)) == pytest.approx(0.0005 / 0.1)
    # all 0.05 (a grid point): accuracy 0 up to 0.049, 1 from 0.05 on -> half a step (0.0005) + 50 steps
    # of 0.001 = 0.0505, over 0.1 -> 0.505
    assert auc(np.full(5, 0.05)) == pytest.approx(0.505)
    # between grid points (0.0505): 0.0005 + 49 * 0.001 = 0.0495 -> 0.495
    assert auc(np.full(5, 0.0505)) == pytest.approx(0.495)
    # missing poses (inf, nan) are failures: half of them halves the accuracy everywhere
    assert auc([0.0, 0.0, np.inf, np.nan]) == pytest.approx(0.5)
    assert auc([0.05, 0.05, np.inf, np.inf]) == pytest.approx(0.505 / 2)
    assert np.isnan(auc([]))


def test_auc_vocap():
    assert auc_vocap(np.zeros(4)) == pytest.approx(1.0)
    assert auc_vocap(np.full(4, 0.2)) == 0.0
    assert auc_vocap([np.inf, np.nan]) == 0.0
    # ties: mrec = [0, .05 x4, .1], mpre = [0, .25, .5, .75, 1, 1]; mrec changes at the first .05 and at .1:
    # 0.05 * 0.25 + 0.05 * 1 = 0.0625 -> 0.625 (the toolbox's tie quirk: 0.5 + 0.5 / N)
    assert auc_vocap(np.full(4, 0.05)) == pytest.approx(0.625)
    # exactly 0.1 is kept (only > 0.1 is capped): 0.1 * 1/4 -> 0.25
    assert auc_vocap(np.full(4, 0.1)) == pytest.approx(0.25)
    # distinct errors: 0.02 * (0.25 + 0.5 + 0.75 + 1 + 1) = 0.07 -> 0.7
    assert auc_vocap([0.08, 0.02, 0.06, 0.04]) == pytest.approx(0.7)
    # half missing -> half: [0, 0, inf, inf] gives mpre 0.5 over the whole range
    assert auc_vocap([0.0, np.inf, 0.0, np.inf]) == pytest.approx(0.5)
    assert auc_vocap([0.05, 0.05, np.inf, np.nan]) == pytest.approx(auc_vocap([0.05, 0.05]) / 2)
    assert auc_vocap([0.05, 0.05]) == pytest.approx(0.75)
    # errors over the cap are failures like missing poses
    assert auc_vocap([0.02, 0.04, 0.06, 0.08, 0.3, 0.5]) == pytest.approx(0.7 * 4 / 6)
    assert np.isnan(auc_vocap([]))


def test_recall():
    assert recall([0.01, 0.03, np.inf, np.nan], 0.02) == pytest.approx(0.25)
    assert recall([0.02], 0.02) == 0.0  # strictly below


# ------------------------------------------------------------------------------------------------------ BOP19


def test_bop19_constants():
    np.testing.assert_allclose(BOP19_VSD_TAUS, np.linspace(0.05, 0.5, 10))
    np.testing.assert_allclose(BOP19_THRESHOLDS, np.linspace(0.05, 0.5, 10))
    np.testing.assert_array_equal(BOP19_MSPD_THRESHOLDS_PX, np.arange(5, 55, 5))


def test_ar_vsd():
    # row 0: 0.22 at every tau, below thresholds 0.25..0.5 (6 of 10); row 1: missing -> (6 * 10) / (2 * 100)
    e = np.stack([np.full(10, 0.22), np.full(10, np.inf)])
    assert ar_vsd(e) == pytest.approx(0.3)
    assert ar_vsd(np.zeros((3, 10))) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        ar_vsd(np.zeros(10))


def test_ar_mssd():
    # 0.012 m with a 0.1 m diameter: below 0.015..0.05 (8 of 10 thresholds); inf never -> 8 / 20
    assert ar_mssd([0.012, np.inf], 0.1) == pytest.approx(0.4)
    # per-error diameters: 0.012 m of a 0.2 m object is 0.06 diameters, below 0.1..0.5 (9 of 10) -> 17 / 20
    assert ar_mssd([0.012, 0.012], [0.1, 0.2]) == pytest.approx(0.85)


def test_ar_mspd_scales_by_image_width():
    e = [6.0, 6.0, 30.0, np.inf]
    # width 640: 6 px < 10..50 (9 of 10), 30 px < 35..50 (4) -> (9 + 9 + 4) / 40
    assert ar_mspd(e, 640) == pytest.approx(0.55)
    # width 320: errors doubled to 12, 12, 60: 12 < 15..50 (8 each), 60 never -> 16 / 40
    assert ar_mspd(e, 320) == pytest.approx(0.4)
    assert ar_mspd(np.array(e) / 2, 320) == pytest.approx(0.55)


def test_bop19_ar_mean_of_three():
    vsd_e = np.stack([np.full(10, 0.22), np.full(10, np.inf)])
    res = bop19_ar(vsd_e, [0.012, np.inf], [6.0, np.inf], 0.1, 320)
    assert res["ar_vsd"] == pytest.approx(0.3)
    assert res["ar_mssd"] == pytest.approx(0.4)
    assert res["ar_mspd"] == pytest.approx(8 / 20)  # 12 px < 15..50
    assert res["ar"] == pytest.approx((0.3 + 0.4 + 0.4) / 3)
    assert set(res) == {"ar", "ar_vsd", "ar_mssd", "ar_mspd"}
