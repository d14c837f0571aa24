"""Scorer groups made as registration makes them (grid rotations at a trial depth; the template matcher's
candidates and depth negatives), refined, labelled by pose error."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rgbtrack.cli import builtin_object
from rgbtrack.data.objects import load_object
from rgbtrack.geometry.camera import project_points
from rgbtrack.geometry.rotations import rotation_grid
from rgbtrack.geometry.se3 import rotation_angle
from rgbtrack.render import make_renderer
from rgbtrack.render.templates import template_bank
from rgbtrack.train.samples import HypothesisSpec, grid_hypotheses, positives, template_hypotheses

GRID = dict(group_size=12, n_pos=1, n_near=3, positive_deg=15.0, depth_std=0.1, refine_iterations=1,
            pos_trans_frac=0.25, source="grid")
K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])


def _truth(seed=0):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = rotation_grid()[rng.integers(252)] @ _small_rotation(rng)
    T[:3, 3] = [0.03, -0.02, 0.6]
    return T


def _small_rotation(rng):
    """A rotation of about 10 deg about a random axis."""
    return Rotation.from_rotvec(rng.normal(size=3) * 0.1).as_matrix()


def test_grid_groups_hold_the_nearest_grid_rotations_at_the_mask_centre_and_a_trial_depth():
    spec = HypothesisSpec(**GRID)
    T_gt = _truth()
    mask = np.zeros((480, 640), bool)
    mask[200:281, 300:361] = True  # box centre (330, 240)
    seen = []

    def refine(T):  # a stand-in refiner that moves every hypothesis by 1 mm along x
        seen.append(T.copy())
        out = T.copy()
        out[:, 0, 3] += 0.001
        return out

    zs = []
    for seed in range(40):
        seen.clear()
        out = grid_hypotheses(T_gt, np.eye(4)[None], mask, K, np.random.default_rng(seed), spec, refine)
        (T_in,) = seen
        assert out.shape == (12, 4, 4)
        # the refiner's output, in a random order
        np.testing.assert_allclose(np.sort(out[:, 0, 3]), np.sort(T_in[:, 0, 3] + 0.001))
        # all from the grid, none twice, the 4 nearest to the truth among them
        d = rotation_angle(rotation_grid()[:, None], T_in[None, :, :3, :3])  # (252, 12)
        assert np.allclose(d.min(0), 0, atol=1e-6) and len(set(d.argmin(0))) == 12
        nearest = np.argsort(rotation_angle(rotation_grid(), T_gt[:3, :3]))[:4]
        assert set(nearest) <= set(d.argmin(0))
        # one translation, on the mask centre's ray
        assert np.allclose(T_in[:, :3, 3], T_in[0, :3, 3])
        np.testing.assert_allclose(project_points(T_in[:1, :3, 3], K)[0], [330, 240], atol=1e-6)
        zs.append(T_in[0, 2, 3])
    log_dz = np.log(np.array(zs) / T_gt[2, 3])
    assert 0.05 < log_dz.std() < 0.16 and abs(log_dz.mean()) < 0.06


def test_positives_count_translation_too():
    spec = HypothesisSpec(**GRID)
    T_gt = _truth()
    T = np.repeat(T_gt[None], 3, 0)
    T[1, 2, 3] += 0.06  # right rotation, 6 cm too far: beyond 0.25 x the 0.2 m diameter
    T[2, :3, :3] = _small_rotation(np.random.default_rng(5)) @ T[2, :3, :3]  # ~10 deg off rotation only
    assert rotation_angle(T[2, :3, :3], T_gt[:3, :3]) < np.deg2rad(15)
    assert positives(T, T_gt, np.eye(4)[None], 0.2, spec).tolist() == [True, False, True]


def test_grid_groups_need_what_they_use():
    with pytest.raises(ValueError, match="depth_std"):
        HypothesisSpec(**{**GRID, "depth_std": None})
    with pytest.raises(ValueError, match="group_size"):
        HypothesisSpec(**{**GRID, "group_size": 1})
    with pytest.raises(ValueError, match="source"):
        HypothesisSpec(**{**GRID, "source": "registration"})
    empty = np.zeros((480, 640), bool)
    with pytest.raises(ValueError, match="mask"):
        grid_hypotheses(_truth(), np.eye(4)[None], empty, K, np.random.default_rng(0), HypothesisSpec(**GRID),
                        lambda T: T)


def test_template_groups_are_the_matchers_candidates_and_depth_negatives():
    obj = load_object(builtin_object("box"), units="m")
    r = make_renderer("mujoco")
    r.set_meshes([obj.mesh])
    bank = template_bank(r, 0, obj.mesh, obj.radius, 2, 48, cache=None)
    spec = HypothesisSpec(group_size=10, n_depth=3, positive_deg=15.0, depth_std=0.1, refine_iterations=1,
                          pos_trans_frac=0.25, source="templates")
    T_gt = _truth(3)
    mask = r.render_poses(0, T_gt[None], K, 640, 480).depth[0] > 0
    seen = []
    out = template_hypotheses(T_gt, np.eye(4)[None], mask, K, np.random.default_rng(0), spec,
                              lambda T: seen.append(T.copy()) or T, bank)
    (T_in,) = seen
    assert out.shape == (10, 4, 4) and {x.tobytes() for x in out} == {x.tobytes() for x in T_in}
    cands, wrong = T_in[:7], T_in[7:]
    err = rotation_angle(cands[:, :3, :3], T_gt[:3, :3])
    near = cands[np.argmin(err)]
    assert np.rad2deg(err.min()) < 15  # a candidate near the truth: the group holds a positive
    # the depth negatives: that candidate slid along its ray by exp(+-[0.2, 0.4])
    assert np.allclose(wrong[:, :3, :3], near[:3, :3])
    f = wrong[:, 2, 3] / near[2, 3]
    assert np.all((np.abs(np.log(f)) >= 0.2 - 1e-9) & (np.abs(np.log(f)) <= 0.4 + 1e-9))
    np.testing.assert_allclose(wrong[:, :3, 3] / f[:, None], np.broadcast_to(near[:3, 3], (3, 3)), atol=1e-9)
    with pytest.raises(ValueError, match="n_depth"):
        HypothesisSpec(**{**GRID, "source": "templates", "depth_std": 0.1})
