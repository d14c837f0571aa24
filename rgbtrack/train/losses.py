"""Training losses of the refine and score networks (torch)."""

from __future__ import annotations

import torch

from rgbtrack.models.refiner import RefineOutput, refined_centre_depth, rotation_step

LOSS_NORMS = ("l2", "l1")
LOSS_KINDS = ("points", "residual")


def point_matching_loss(
    out: RefineOutput, T_in: torch.Tensor, T_gt: torch.Tensor, points: torch.Tensor, radius: torch.Tensor,
    rot_rep: str, rot_normalizer: float, trans_rep: str,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """CosyPose / MegaPose's disentangled loss: the refined pose taken apart into its rotation, its image-plane
    shift and its depth, each combined with the ground truth's other parts and scored by the mean L1 distance
    of the object's points to where the ground truth puts them, in units of the object's radius.

    out: the refiner's raw outputs for T_in; T_in, T_gt: (N, 4, 4); points: (N, P, 3) object-frame points of
    each item's object; radius: (N,) metres -> (rot + xy + z, {"rot": .., "xy": .., "z": ..}).
    """
    dR = rotation_step(out, rot_rep, rot_normalizer)
    r = radius.reshape(-1, 1).to(out.trans)
    R_gt, t_gt = T_gt[:, :3, :3], T_gt[:, :3, 3]
    uv, z = refined_centre_depth(T_in[:, :3, 3], out.trans, r, trans_rep)
    uv_gt, z_gt = t_gt[:, :2] / t_gt[:, 2:3], t_gt[:, 2:3]
    target = points @ R_gt.transpose(1, 2) + t_gt[:, None]

    def dist(R, t):  # mean over points of the L1 distance, / radius: (N,)
        return ((points @ R.transpose(1, 2) + t[:, None]) - target).abs().sum(-1).mean(-1) / r[:, 0]

    parts = {
        "rot": dist(dR @ T_in[:, :3, :3], t_gt).mean(),
        "xy": dist(R_gt, torch.cat([uv * z_gt, z_gt], 1)).mean(),
        "z": dist(R_gt, torch.cat([uv_gt * z, z], 1)).mean(),
    }
    return parts["rot"] + parts["xy"] + parts["z"], {k: v.detach() for k, v in parts.items()}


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
