"""Start-pose distributions of refiner items."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rgbtrack.train.perturb import perturb_poses_gaussian
from rgbtrack.train.samples import HypothesisSpec, sample_hypotheses


def test_gaussian_perturbation_has_megapose_statistics():
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]
    out = perturb_poses_gaussian(np.repeat(T[None], 20000, 0), np.random.default_rng(0), (0.01, 0.01, 0.05),
                                 np.deg2rad(15.0))
    dt = out[:, :3, 3] - T[:3, 3]
    np.testing.assert_allclose(dt.std(0), [0.01, 0.01, 0.05], rtol=0.03)
    np.testing.assert_allclose(dt.mean(0), 0.0, atol=0.002)
    euler = Rotation.from_matrix(out[:, :3, :3]).as_euler("xyz")
    np.testing.assert_allclose(np.rad2deg(euler.std(0)), 15.0, rtol=0.05)


def test_hypothesis_spec_asks_for_what_its_distribution_needs():
    spec = HypothesisSpec(group_size=1, distribution="gaussian", trans_std=(0.01, 0.01, 0.05), rot_std_deg=15.0)
    T = sample_hypotheses(np.eye(4), np.random.default_rng(0), spec)
    assert T.shape == (1, 4, 4)
    with pytest.raises(ValueError, match="trans_std"):
        HypothesisSpec(group_size=1, distribution="gaussian", rot_std_deg=15.0)
    with pytest.raises(ValueError, match="distribution"):
        HypothesisSpec(group_size=1, distribution="normal", trans_std=(0.01, 0.01, 0.05), rot_std_deg=15.0)
    with pytest.raises(ValueError, match="trans_scale_p"):
        HypothesisSpec(group_size=1, trans_max=(0.02, 0.02, 0.05), rot_max_deg=20.0)
