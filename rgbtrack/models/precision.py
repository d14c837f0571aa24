"""The arithmetic precision networks run in, for training and inference alike: one rule per device."""

from __future__ import annotations

from contextlib import nullcontext

import torch

from rgbtrack.errors import ConfigError

PRECISIONS = ("auto", "bf16", "fp16", "fp32")


def resolve_precision(precision: str, device: str, key: str = "precision") -> str:
    """``auto``: bf16 on CUDA GPUs that support it (else fp16), bf16 on AVX-512 CPUs, fp32 on other CPUs.

    On an AVX2-only CPU bf16 autocast is emulated: scripts/bench_train.py timed a RefineNet step at 8.1 s
    against 0.87 s in fp32, while on AVX-512 CPUs bf16 was 1.0-1.8x faster than fp32 by machine (and the refiner's
    inference 2.5x faster on an AMX Xeon). ``key`` names the config key in the error.
    """
    if precision not in PRECISIONS:
        raise ConfigError(f"{key} must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision != "auto":
        return precision
    if str(device).startswith("cuda"):
        return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    return "bf16" if torch.backends.cpu.get_cpu_capability().startswith("AVX512") else "fp32"


def autocast(precision: str, device: str | torch.device):
    """The autocast context of a resolved precision on ``device`` (nothing for fp32)."""
    if precision == "fp32":
        return nullcontext()
    dtype = torch.bfloat16 if precision == "bf16" else torch.float16
    return torch.autocast(torch.device(device).type, dtype=dtype)
