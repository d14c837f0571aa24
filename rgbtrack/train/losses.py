"""Training losses of the refine and score networks (torch)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from rgbtrack.geometry.flow import map_grid, pose_flow, subsample
from rgbtrack.models.refiner import FLOW_STRIDE, FlowOutput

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


def flow_targets(A: torch.Tensor, T_hyp: torch.Tensor, T_gt: torch.Tensor, radius: torch.Tensor, K_crop: torch.Tensor,
                 mask_B: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The flow head's ground truth for crop pairs.

    A: (N, C, S, S) network input of the renders (its channels 3:6 the normalised xyz, 0 off the object);
    T_hyp, T_gt: (N, 4, 4); radius: (N,) metres; K_crop: (N, 3, 3); mask_B: (N, S, S) bool, the object's
    visible mask in the observed crop -> flow (N, 2, S/4, S/4) crop pixels, on (N, S/4, S/4) bool: the
    pixel is on the rendered object, and seen (N, S/4, S/4) bool: it lands inside the crop on the visible mask.
    """
    S = A.shape[-1]
    xyz_n = subsample(A[:, 3:6].float(), FLOW_STRIDE)
    on = (xyz_n != 0).any(1)
    xyz = xyz_n * radius.reshape(-1, 1, 1, 1).float() + T_hyp[:, :3, 3, None, None].float()
    grid = map_grid(S, FLOW_STRIDE, A.device)
    flow, ok = pose_flow(xyz, on, K_crop.float(), T_hyp.float(), T_gt.float(), grid)
    uv = (grid[None] + flow).round().long()
    inside = (uv >= 0).all(1) & (uv < S).all(1)
    n = torch.arange(len(A), device=A.device)[:, None, None]
    hit = mask_B[n, uv[:, 1].clamp(0, S - 1), uv[:, 0].clamp(0, S - 1)]
    return flow, on, ok & inside & hit


def flow_loss(out: FlowOutput, flow_gt: torch.Tensor, on: torch.Tensor, seen: torch.Tensor, w_conf: float = 0.1,
              match_px: float = FLOW_STRIDE) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Charbonnier end-point error (in map pixels) on the rendered pixels that are seen in the observed crop,
    plus ``w_conf`` x BCE of the confidence on every rendered pixel (target: seen and matched within
    ``match_px`` crop pixels) -> (loss, {"epe_px": mean end-point error in crop pixels, "conf_bce": ..}).
    """
    err = (out.flow.float() - flow_gt).norm(dim=1)  # (N, h, w) crop pixels
    m = seen.float()
    epe = (torch.sqrt((err / FLOW_STRIDE) ** 2 + 0.01) * m).sum() / m.sum().clamp_min(1.0)
    target = (seen & (err.detach() < match_px)).float()
    bce = F.binary_cross_entropy_with_logits(out.conf.float(), target, reduction="none")
    bce = (bce * on.float()).sum() / on.float().sum().clamp_min(1.0)
    return epe + w_conf * bce, {"epe_px": ((err * m).sum() / m.sum().clamp_min(1.0)).detach(), "conf_bce": bce.detach()}
