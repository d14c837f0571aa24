"""Losses of the refine and score networks."""

from __future__ import annotations

import pytest
import torch

from rgbtrack.train.losses import pairwise_hinge, refiner_loss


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
