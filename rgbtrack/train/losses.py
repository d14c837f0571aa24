"""Training losses of the refine and score networks (torch)."""

from __future__ import annotations

import torch

LOSS_NORMS = ("l2", "l1")


def refiner_loss(
    trans_pred: torch.Tensor, trans_target: torch.Tensor, rot_pred: torch.Tensor, rot_target: torch.Tensor,
    w_trans: float, w_rot: float, rot_scale: float = 1.0, norm: str = "l2",
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted L2 (squared) or L1 on the translation and rotation residuals.

    trans_*: (N, 3) in the refiner's translation units; rot_*: (N, 3) axis-angle radians (divided by
    ``rot_scale``, the rot_normalizer, so both terms are O(1)) or (N, 3, 3) matrices
    -> (loss, {"trans": .., "rot": ..}).
    """
    if norm not in LOSS_NORMS:
        raise ValueError(f"loss norm must be one of {list(LOSS_NORMS)}, got {norm!r}")
    err = torch.square if norm == "l2" else torch.abs
    lt = err(trans_pred - trans_target).flatten(1).sum(1).mean()
    lr = err((rot_pred - rot_target) / rot_scale).flatten(1).sum(1).mean()
    return w_trans * lt + w_rot * lr, {"trans": lt.detach(), "rot": lr.detach()}


def pairwise_hinge(logits: torch.Tensor, positive: torch.Tensor, margin: float) -> torch.Tensor:
    """Mean of max(0, s_neg - s_pos + margin) over every (positive, negative) pair of each group.

    logits: (G, L) scores; positive: (G, L) bool. Groups without a positive or a negative add nothing.
    """
    pos = positive.bool()
    diff = logits[:, None, :] - logits[:, :, None] + margin  # [g, i, j] = s_j - s_i + margin
    pairs = pos[:, :, None] & ~pos[:, None, :]  # i positive, j negative
    n = pairs.sum()
    if n == 0:
        return logits.sum() * 0.0
    return (torch.relu(diff) * pairs).sum() / n
