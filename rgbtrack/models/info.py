"""Model size and cost: trainable parameters and forward FLOPs per crop pair."""

import torch
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

from rgbtrack.models.scorer import ScoreNet


def count_parameters(model) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def flops_per_pair(model, crop_size: int, in_channels: int, group_size: int | None = None) -> int:
    """Forward FLOPs (multiply and add counted apart) for one crop pair, in eval mode.

    A model whose forward takes a group size (ScoreNet) needs ``group_size``: one group of that many pairs
    is run and the count divided by it, since the cross-hypothesis attention grows with the group.
    """
    if isinstance(model, ScoreNet) and group_size is None:
        raise ValueError("ScoreNet needs a group_size to count its FLOPs")
    n = group_size or 1
    param = next(model.parameters())
    A = torch.zeros(n, in_channels, crop_size, crop_size, dtype=param.dtype, device=param.device)
    args = (A, A.clone()) if group_size is None else (A, A.clone(), group_size)
    was_training, fastpath = model.training, torch.backends.mha.get_fastpath_enabled()
    model.eval()
    # The counter sees only the ops it has formulas for: the fused eval-mode transformer kernel and CPU
    # flash attention would count as 0, so attention runs as plain matmuls here, the same on any device.
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with torch.no_grad(), sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
            model(*args)
    finally:
        model.train(was_training)
        torch.backends.mha.set_fastpath_enabled(fastpath)
    return counter.get_total_flops() // n


def describe(model, crop_size: int, in_channels: int, group_size: int | None = None) -> str:
    """One line such as "RefineNet: 1.10M parameters, 0.45 GFLOPs per pair (crop 128, 6 channels)"."""
    flops = flops_per_pair(model, crop_size, in_channels, group_size)
    group = "" if group_size is None else f", groups of {group_size}"
    return (
        f"{type(model).__name__}: {count_parameters(model) / 1e6:.2f}M parameters, {flops / 1e9:.2f} GFLOPs per pair "
        f"(crop {crop_size}, {in_channels} channels{group})"
    )
