"""Registration without depth (silhouette candidates, Algorithm 1, the area search), with depth, its errors."""

from __future__ import annotations

import numpy as np
import pytest

from rgbtrack.cli import SHIPPED_BUNDLE
from rgbtrack.errors import ConfigError, RgbtrackError
from rgbtrack.infer.estimator import Observation, PoseEstimator
from rgbtrack.infer.register import RegisterSettings, Registrar, RegistrationError
from tests.infer.conftest import gt_centred, rot_err_deg


def _first(box_seq, depth=False):
    return Observation(box_seq.rgb(0), box_seq.K, mask=box_seq.mask(0), depth=box_seq.depth(0) if depth else None)


@pytest.mark.parametrize("method", ["area_search", pytest.param("binary_search", marks=pytest.mark.slow)])
def test_registration_finds_depth_from_a_wrong_start(estimator, box_seq, box_object, box_symmetries, method):
    # A coarse 42-rotation grid keeps the binary search short; the binary search starts far from the true
    # depth (mid-range 1.1 m), the area search at each rotation's own area depth. Algorithm 1 runs with the
    # refiner it was written for, the regression head (box_regression.pt, the paper's rows of
    # scripts/track_results.py): with the shipped flow head it lands 6.5 % off in depth here.
    if method == "binary_search":
        estimator = PoseEstimator.from_bundle(SHIPPED_BUNDLE.with_name("box_regression.pt"), [box_object],
                                              renderer=estimator.renderer)
    grid = Registrar(estimator).R_grid[::6]
    reg = Registrar(estimator, RegisterSettings.from_config(method=method, z_range=(0.2, 2.0)), R_grid=grid)
    obs = _first(box_seq)
    res = reg(obs, 0)
    t_gt = gt_centred(box_seq, box_object, 0)[:3, 3]
    z_gt = t_gt[2]
    assert abs(res.T_cam_obj[2, 3] - z_gt) < 0.05 * z_gt
    assert np.linalg.norm(res.T_cam_obj[:2, 3] - t_gt[:2]) < 0.02
    if method == "binary_search":
        assert abs(res.trials[0][0] - z_gt) > 0.05 * z_gt  # its first round, at mid-range, is far off
    else:
        # Its rounds end at the true depth, where the best pose's silhouette has the mask's area (they stop
        # when z would move < tol = 1 cm: an area within 4 % at 0.5 m).
        z_last, area_ratio = res.trials[-1]
        assert abs(z_last - z_gt) < 0.05 * z_gt and abs(area_ratio - 1) < 0.05, res.trials


def test_template_candidates_register_the_first_frame(estimator, box_seq, box_object, box_symmetries):
    reg = Registrar(estimator)
    assert reg.settings.method == "templates"  # the default
    res = reg(_first(box_seq), 0)
    T_gt = gt_centred(box_seq, box_object, 0)
    assert rot_err_deg(res.T_cam_obj[:3, :3], T_gt[:3, :3], box_symmetries) < 15
    assert abs(res.T_cam_obj[2, 3] - T_gt[2, 3]) < 0.05 * T_gt[2, 3]
    assert np.linalg.norm(res.T_cam_obj[:2, 3] - T_gt[:2, 3]) < 0.02
    assert res.hypotheses == reg.settings.candidates and len(res.pool) == res.hypotheses
    # before any network, each rotation sits at the depth its own silhouette implies: the true rotation's
    # is the true depth, within the bank's view spacing
    z = reg.area_depths(_first(box_seq), 0, T_gt[None, :3, :3])[0]
    assert abs(z - T_gt[2, 3]) < 0.06 * T_gt[2, 3]


@pytest.mark.slow
def test_trained_weights_register_better_than_untrained(estimator, untrained_estimator, box_seq, box_object,
                                                        box_symmetries):
    T_gt = gt_centred(box_seq, box_object, 0)
    errs = {}
    for name, est in (("trained", estimator), ("untrained", untrained_estimator)):
        T = Registrar(est)(_first(box_seq), 0).T_cam_obj
        errs[name] = (rot_err_deg(T[:3, :3], T_gt[:3, :3], box_symmetries), np.linalg.norm(T[:3, 3] - T_gt[:3, 3]))
    assert errs["trained"][0] < 15.0, errs
    assert errs["trained"][0] < errs["untrained"][0] and errs["trained"][1] < errs["untrained"][1], errs


def test_bad_masks_are_refused(estimator, box_seq):
    rgb = box_seq.rgb(0)
    with pytest.raises(RegistrationError, match="mask is empty"):
        Registrar(estimator)(Observation(rgb, box_seq.K, mask=np.zeros(rgb.shape[:2], bool), source="f0"), 0)
    with pytest.raises(ValueError, match="mask is 320x240 but the image is 640x480"):
        Observation(rgb, box_seq.K, mask=np.ones((240, 320), bool))
    with pytest.raises(ConfigError, match="register method"):
        RegisterSettings.from_config(method="sideways")
    assert issubclass(RegistrationError, RgbtrackError)  # so an entry point ends it in one line
