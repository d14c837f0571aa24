"""The flow head's ground truth and pose solve on real renders, and the head training from the CLI."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rgbtrack.data.objects import load_object
from rgbtrack.geometry.flow import pose_flow, pose_gauss_newton
from rgbtrack.geometry.pose_error import add
from rgbtrack.geometry.se3 import make_T
from rgbtrack.models.bundle import load_bundle
from rgbtrack.models.crops import crop_pairs
from rgbtrack.models.inputs import pair_inputs
from rgbtrack.models.predictors import pose_from_flow
from rgbtrack.models.refiner import FlowOutput
from rgbtrack.render import make_renderer
from rgbtrack.train.losses import flow_targets
from tests.conftest import REPO

from .test_train import TINY, _scalars, run_cli

S = 128


def test_pose_flow_and_the_gauss_newton_solve_invert_each_other():
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.05, 0.05, (1, 3, 1, 200))  # object points, one row of a "map"
    K = np.array([[600.0, 0, 64], [0, 600, 64], [0, 0, 1]])
    T_A = make_T(Rotation.random(random_state=1).as_matrix(), np.array([0.01, -0.02, 0.6]))
    T_B = make_T(Rotation.from_rotvec([0.1, -0.2, 0.15]).as_matrix() @ T_A[:3, :3], T_A[:3, 3] + [0.01, 0.0, 0.03])
    pts = p[0, :, 0].T
    xyz_A = (pts @ T_A[:3, :3].T + T_A[:3, 3]).T[None, :, None]
    uv_A = xyz_A[0, :2, 0] / xyz_A[0, 2:, 0] * 600 + 64
    flow, ok = pose_flow(torch.from_numpy(xyz_A), torch.ones(1, 1, 200, dtype=bool), torch.from_numpy(K)[None],
                         torch.from_numpy(T_A)[None], torch.from_numpy(T_B)[None], torch.from_numpy(uv_A)[:, None])
    uv_B = (uv_A + flow[0, :, 0].numpy()).T
    q = pts @ T_B[:3, :3].T + T_B[:3, 3]
    assert ok.all() and np.allclose(uv_B, q[:, :2] / q[:, 2:] * 600 + 64, atol=1e-6)
    T = pose_gauss_newton(pts, uv_B, np.ones(len(pts)), K, T_A, iterations=10)
    assert add(T[:3, :3], T[:3, 3], T_B[:3, :3], T_B[:3, 3], pts) < 1e-5
    # an outlier in ten is held by the Huber weights
    bad = uv_B.copy()
    bad[::10] += 40.0
    T = pose_gauss_newton(pts, bad, np.ones(len(pts)), K, T_A, iterations=10)
    assert add(T[:3, :3], T[:3, 3], T_B[:3, :3], T_B[:3, 3], pts) < 0.002


@pytest.fixture(scope="module")
def box_pairs():
    """Crop pairs of the shipped box: A rendered at hypotheses T_A, B a render at T_B on a flat background."""
    obj = load_object(REPO / "rgbtrack/assets/objects/box/box.obj")
    ren = make_renderer("mujoco")
    ren.set_meshes([obj.mesh])
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    rng = np.random.default_rng(3)
    T_B, T_A = [], []
    for i in range(6):
        T = make_T(Rotation.random(random_state=10 + i).as_matrix(), np.array([0.02, -0.01, 0.6]))
        T_B.append(T)
        dR = Rotation.from_rotvec(rng.normal(size=3) * np.deg2rad(6)).as_matrix()
        T_A.append(make_T(dR @ T[:3, :3], T[:3, 3] + rng.normal(size=3) * [0.008, 0.008, 0.02]))
    T_A, T_B = np.stack(T_A), np.stack(T_B)
    out = []
    for Ta, Tb in zip(T_A, T_B, strict=True):
        r = ren.render_poses(0, Tb[None], K, 640, 480)
        rgb = np.where(r.depth[0][..., None] > 0, r.rgb[0], np.uint8(90))
        pairs = crop_pairs(ren, 0, rgb, r.depth[0], K, Ta[None], obj.radius, 1.2, S)
        out.append(pairs)
    return obj, T_A, T_B, out


def test_flow_targets_carry_the_render_onto_the_observed_silhouette_and_the_solve_recovers_the_pose(box_pairs):
    obj, T_A, T_B, pairs = box_pairs
    pts = obj.model_points()
    for Ta, Tb, p in zip(T_A, T_B, pairs, strict=True):
        n = 1
        A, _ = pair_inputs(torch.from_numpy(p.rgb_A), torch.from_numpy(p.depth_A), torch.from_numpy(p.rgb_B), None,
                           torch.from_numpy(p.K_crop), torch.as_tensor(Ta[None, :3, 3], dtype=torch.float32),
                           torch.full((n,), obj.radius), min_depth=0.001)
        mask_B = torch.from_numpy(p.depth_B > 0)  # the observed object's silhouette in the crop
        flow, on, seen = flow_targets(A, torch.from_numpy(Ta[None]), torch.from_numpy(Tb[None]),
                                      torch.full((n,), obj.radius), torch.from_numpy(p.K_crop), mask_B)
        assert on.sum() > 100 and seen.sum() > 0.9 * on.sum()  # a few points hide behind the object itself
        out = FlowOutput(flow=flow, conf=torch.where(on, 10.0, -10.0))  # the exact flow, as the head should give
        T = pose_from_flow(out, A, Ta[None], torch.full((n,), obj.radius), p.K_crop)[0]
        # within the crop's 1/4-pixel sampling: far below the start's error
        e0 = add(Ta[:3, :3], Ta[:3, 3], Tb[:3, :3], Tb[:3, 3], pts)
        e1 = add(T[:3, :3], T[:3, 3], Tb[:3, :3], Tb[:3, 3], pts)
        assert e1 < 0.05 * e0 and e1 < 0.001, (e0, e1)


@pytest.mark.slow
def test_the_default_flow_head_trains_from_the_cli_and_its_end_point_error_falls(tmp_path, tiny_data):
    out = tmp_path / "flow"
    run_cli("train", "model=refiner", f"data={tiny_data}", f"out={out}", "train.max_steps=40",  # the default head
            "train.batch_size=8", "train.lr=2e-3", *TINY)
    assert load_bundle(out / "bundle.pt", require=("refiner",))["refiner"].net["head"] == "flow"
    epe = _scalars(out, "train/epe_px")
    assert len(epe) == 40 and epe[-8:].mean() < 0.8 * epe[:8].mean(), epe


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("flow") / "gen"
    run_cli("gen_data", "n=30", f"out={out}", "scene=small", "object_set=box", "progress=false")
    return out
