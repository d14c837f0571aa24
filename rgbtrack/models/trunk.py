"""FoundationPose's shared pair encoder: two crops in, a sequence of tokens out.

Channel counts are FoundationPose's (64, 128, 256, 512) scaled by ``width``; width 1.0 is the published
network. Tokens get FoundationPose's positional code over the row-major token index ("1d") or a 2D code
of the token's row and column ("2d"): from RGB alone, depth and rotation show as how the offsets between
the two crops vary across the crop, which needs each token's (x, y); a 1D code over the index carries the
column only in frequencies that do not line up with the row length. Convolutions keep their bias ahead
of BatchNorm as FoundationPose's layers do, so the two networks hold the same tensors layer for layer.
"""

import math

import torch
from torch import nn

from rgbtrack.geometry.se3 import check_shape
from rgbtrack.models.inputs import IN_CHANNELS


def _channels(c, width):
    """``c`` scaled by ``width``, at least 8 so that tiny widths still give usable layers."""
    return max(8, round(c * width))


def _conv_bn_relu(c_in, c_out, kernel_size, stride):
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel_size, stride, padding=(kernel_size - 1) // 2),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


def sinusoidal_embedding(n, dim, device=None, dtype=torch.float32):
    """Transformer sine/cosine code over token index: (n, dim), sin on even and cos on odd channels."""
    position = torch.arange(n, device=device, dtype=torch.float64)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, device=device, dtype=torch.float64) * (-math.log(10000.0) / dim))
    pe = torch.zeros(n, dim, device=device, dtype=torch.float64)
    pe[:, 0::2] = torch.sin(position * freq)
    pe[:, 1::2] = torch.cos(position * freq[: dim // 2])
    return pe.to(dtype)


def sinusoidal_embedding_2d(h, w, dim, device=None, dtype=torch.float32):
    """2D sine/cosine code of the row-major tokens of an h x w grid (MAE's): (h * w, dim), the first half
    of the channels codes the row, the second the column, each as sin then cos over dim / 4 frequencies."""
    if dim % 4:
        raise ValueError(f"a 2D positional code needs a channel count divisible by 4, got {dim}")
    freq = 1.0 / 10000.0 ** (torch.arange(dim // 4, device=device, dtype=torch.float64) / (dim // 4))
    rows, cols = torch.meshgrid(torch.arange(h, device=device, dtype=torch.float64),
                                torch.arange(w, device=device, dtype=torch.float64), indexing="ij")
    parts = [f(pos.reshape(-1, 1) * freq) for pos in (rows, cols) for f in (torch.sin, torch.cos)]
    return torch.cat(parts, 1).to(dtype)


POSITIONS = ("1d", "2d")


class ResBlock(nn.Module):
    """Basic residual block: conv3x3-BN-ReLU-conv3x3-BN plus identity, then ReLU. (N, c, H, W) -> same."""

    def __init__(self, c: int):
        super().__init__()
        self.conv1 = nn.Conv2d(c, c, 3, padding=1)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, c, 3, padding=1)
        self.bn2 = nn.BatchNorm2d(c)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x):
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + x)


class PairEncoder(nn.Module):
    """Encode crop pairs into tokens: A, B (N, C_in, S, S) -> (N, (S/8)^2, dim), dim = round(512 * width).

    A and B share the first stage (stacked on the batch axis, so BatchNorm sees both), are concatenated on
    channels at 1/4 resolution and go through a joint stage: FoundationPose's late fusion (early fusion
    measured worse, docs/training.md#measured-choices). Tokens carry a fixed sinusoidal positional code:
    over the row-major token index ("1d", FoundationPose's) or over row and column ("2d").
    """

    def __init__(self, width: float = 1.0, in_channels: int = IN_CHANNELS, positions: str = "2d"):
        super().__init__()
        if positions not in POSITIONS:
            raise ValueError(f"positions must be one of {list(POSITIONS)}, got {positions!r}")
        c1, c2, c3 = _channels(64, width), _channels(128, width), _channels(512, width)
        self.in_channels = in_channels
        self.positions = positions
        self.dim = c3
        self.encode_single = nn.Sequential(
            _conv_bn_relu(in_channels, c1, 7, 2),
            _conv_bn_relu(c1, c2, 3, 2),
            ResBlock(c2),
            ResBlock(c2),
        )
        self.encode_pair = nn.Sequential(
            ResBlock(2 * c2),
            ResBlock(2 * c2),
            _conv_bn_relu(2 * c2, c3, 3, 2),
            ResBlock(c3),
            ResBlock(c3),
        )
        # Made for the grid seen and remade when it changes. A plain attribute, not a buffer: checkpoints
        # stay independent of the crop sizes seen, and DDP has nothing to broadcast.
        self.pos_embed = torch.zeros(0, self.dim)
        self._grid = None

    def _positions(self, h, w, like):
        if self._grid != (h, w) or self.pos_embed.device != like.device:
            if self.positions == "1d":
                self.pos_embed = sinusoidal_embedding(h * w, self.dim, like.device)
            else:
                self.pos_embed = sinusoidal_embedding_2d(h, w, self.dim, like.device)
            self._grid = (h, w)
        return self.pos_embed.to(like.dtype)

    def pair_features(self, A, B):
        """A, B: (N, C_in, S, S) -> the joint features at 1/4 (N, 2 c2, S/4, S/4) and at 1/8 (N, dim, S/8, S/8)."""
        A = check_shape(A, ("N", self.in_channels, "H", "W"), "A")
        B = check_shape(B, tuple(A.shape), "B")
        h, w = A.shape[-2:]
        if h % 8 or w % 8:
            raise ValueError(f"crop size must be divisible by 8 (three stride-2 stages), got {h}x{w}")
        n = A.shape[0]
        x4 = self.encode_single(torch.cat([A, B], 0))
        x4 = torch.cat([x4[:n], x4[n:]], 1)
        return x4, self.encode_pair(x4)

    def forward(self, A, B):
        """A, B: (N, C_in, S, S) -> tokens (N, (S/8)^2, dim)."""
        x = self.pair_features(A, B)[1]
        tokens = x.flatten(2).transpose(1, 2)
        return tokens + self._positions(x.shape[-2], x.shape[-1], tokens)
