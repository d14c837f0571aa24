"""Scale recovery of a mesh of unknown scale: the paper's search against depth, and the RGB-only variants."""

from __future__ import annotations

import pytest

from rgbtrack.cli import SHIPPED_BUNDLE
from rgbtrack.data.objects import load_object
from rgbtrack.infer.estimator import Observation, PoseEstimator
from rgbtrack.infer.register import RegisterSettings, Registrar
from rgbtrack.infer.scale import scale_binary_search, scale_from_depth, scale_from_distance, scale_from_size
from tests.infer.conftest import gt_centred


@pytest.mark.parametrize("wrong", [3.0, 0.5])
def test_scale_recovered_for_a_mesh_scaled_wrongly(box_seq, box_object, estimator, wrong):
    # The user's CAD file is `wrong` times too large; the recovered factor should undo it.
    scaled = load_object(box_seq.mesh_path, units="m", scale=wrong)
    est = PoseEstimator.from_bundle(SHIPPED_BUNDLE, [scaled], renderer=estimator.renderer)
    # The scaled mesh needs a template bank of its own: 642 views (a quarter of the default's build) are
    # enough to fix the rotation and the ray
    coarse = RegisterSettings.from_config(bank_views=3)
    reg = Registrar(est, coarse, R_grid=Registrar(est).R_grid[::6])
    obs = Observation(box_seq.rgb(0), box_seq.K, mask=box_seq.mask(0), depth=box_seq.depth(0))
    res = scale_binary_search(reg, obs, 0)
    assert res.scale == pytest.approx(1 / wrong, rel=0.1), res.trials
    # the default's one-dimensional answer: an RGB registration (template candidates, each at its own
    # depth) fixes the rotation and ray; the depths' ratio is the scale
    one = scale_from_depth(Registrar(est, coarse), obs, 0)
    assert one.scale == pytest.approx(1 / wrong, rel=0.05), one.trials
    z_gt = gt_centred(box_seq, box_object, 0)[2, 3]
    rgb_only = scale_from_distance(reg, Observation(obs.rgb, obs.K, mask=obs.mask), 0, distance=z_gt)
    assert rgb_only.scale == pytest.approx(1 / wrong, rel=0.1)
    assert rgb_only.T_cam_obj[2, 3] == pytest.approx(z_gt)
    assert scale_from_size(scaled.diameter, box_object.diameter) == pytest.approx(1 / wrong)
    estimator.renderer.set_meshes([box_object.mesh])  # the shared renderer back to the true box


def test_scale_errors(estimator, box_seq):
    obs = Observation(box_seq.rgb(0), box_seq.K, mask=box_seq.mask(0))
    for search in (scale_binary_search, scale_from_depth):
        with pytest.raises(ValueError, match="needs valid depth"):
            search(Registrar(estimator), obs, 0)
    with pytest.raises(ValueError, match="diameters must be > 0"):
        scale_from_size(0.0, 0.1)
