"""Losses of the refine and score networks."""

from __future__ import annotations

import pytest
import torch

from rgbtrack.geometry.se3 import axis_angle_to_matrix
from rgbtrack.models.refiner import RefineOutput, refine_targets
from rgbtrack.train.losses import pairwise_hinge, point_matching_loss, refiner_loss


def test_refiner_loss_l2_and_l1_weigh_each_term():
    tp, tt = torch.tensor([[0.5, -1.0, 2.0]]), torch.zeros(1, 3)
    rp, rt = torch.tensor([[0.2, 0.0, 0.0]]), torch.zeros(1, 3)
    loss, parts = refiner_loss(tp, tt, rp, rt, w_trans=2.0, w_rot=3.0, rot_scale=0.1)
    assert parts["trans"].item() == pytest.approx(0.25 + 1.0 + 4.0)
    assert parts["rot"].item() == pytest.approx(4.0)  # (0.2 / 0.1) ** 2
    assert loss.item() == pytest.approx(2 * 5.25 + 3 * 4.0)
    loss, parts = refiner_loss(tp, tt, rp, rt, w_trans=2.0, w_rot=3.0, rot_scale=0.1, norm="l1")
    assert parts["trans"].item() == pytest.approx(3.5) and parts["rot"].item() == pytest.approx(2.0)
    with pytest.raises(ValueError, match="norm"):
        refiner_loss(tp, tt, rp, rt, 1.0, 1.0, norm="huber")


def test_pairwise_hinge_counts_only_violated_positive_negative_pairs():
    logits = torch.tensor([[1.0, 0.95, 0.0], [0.0, 1.0, 2.0]])
    positive = torch.tensor([[True, False, False], [False, False, False]])
    # group 0: (0, 1) violates the margin by 0.05, (0, 2) does not; group 1 has no positive
    assert pairwise_hinge(logits, positive, 0.1).item() == pytest.approx(0.05 / 2)


def _pose_pairs(n: int = 6, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    T_gt = torch.eye(4).repeat(n, 1, 1)
    T_gt[:, :3, 3] = torch.tensor([0.02, -0.01, 0.6]) + 0.01 * torch.randn(n, 3, generator=g)
    return T_gt, 0.03 * torch.randn(n, 200, 3, generator=g), torch.full((n,), 0.05)


@pytest.mark.parametrize("trans_rep", ["image", "radius"])
def test_point_matching_loss_takes_the_error_apart(trans_rep):
    T_gt, pts, r = _pose_pairs()
    n = len(T_gt)

    def parts_for(T_in, trans=None, rot=None):
        out = RefineOutput(trans=torch.zeros(n, 3) if trans is None else trans,
                           rot=torch.zeros(n, 3) if rot is None else rot)
        return point_matching_loss(out, T_in, T_gt, pts, r, "axis_angle", 0.35, trans_rep)

    # the exact update has no loss
    T_in = T_gt.clone()
    T_in[:, :3, :3] = axis_angle_to_matrix(torch.tensor([[0.1, -0.05, 0.02]]).repeat(n, 1)) @ T_in[:, :3, :3]
    T_in[:, :3, 3] += torch.tensor([0.01, -0.004, 0.03])
    t, rv = refine_targets(T_in, T_gt, r, "axis_angle", trans_rep)
    loss, _ = parts_for(T_in, t, torch.atanh(rv / 0.35))
    assert loss.item() < 1e-4
    # each kind of error shows in its own term only
    T_rot = T_gt.clone()
    T_rot[:, :3, :3] = axis_angle_to_matrix(torch.tensor([[0.0, 0.2, 0.0]]).repeat(n, 1))
    _, p = parts_for(T_rot)
    assert p["rot"] > 0.05 and p["xy"] < 1e-5 and p["z"] < 1e-5
    T_z = T_gt.clone()
    T_z[:, :3, 3] *= 1.1  # along the viewing ray: depth only
    _, p = parts_for(T_z)
    assert p["z"] > 0.5 and p["rot"] < 1e-5 and p["xy"] < 1e-5
    T_xy = T_gt.clone()
    T_xy[:, 0, 3] += 0.01
    _, p = parts_for(T_xy)
    assert p["xy"] > 0.1 and p["rot"] < 1e-5 and p["z"] < 1e-5


def test_point_matching_loss_gradient_descent_reaches_the_ground_truth():
    T_gt, pts, r = _pose_pairs(4, seed=1)
    T_in = T_gt.clone()
    T_in[:, :3, :3] = axis_angle_to_matrix(torch.tensor([[0.15, 0.1, -0.1]]).repeat(4, 1))
    T_in[:, :3, 3] += torch.tensor([0.01, 0.01, -0.04])
    trans = torch.zeros(4, 3, requires_grad=True)
    rot = torch.zeros(4, 3, requires_grad=True)
    opt = torch.optim.Adam([trans, rot], lr=0.05)
    first = None
    for _ in range(300):
        loss, _ = point_matching_loss(RefineOutput(trans, rot), T_in, T_gt, pts, r, "axis_angle", 0.35, "image")
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.02 * first
