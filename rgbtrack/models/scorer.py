"""FoundationPose's pose scorer: ranks the L pose hypotheses of one observation against each other."""

import torch
from torch import nn

from rgbtrack.models.inputs import IN_CHANNELS
from rgbtrack.models.trunk import PairEncoder


class ScoreNet(nn.Module):
    """Hypothesis scorer: PairEncoder, attention over each pair's tokens, then across its group.

    forward(A, B (N, C_in, S, S), group_size L, chunk) -> logits (G, L), N = G * L, where the L consecutive
    pairs of a group are the hypotheses of one observation. The cross-hypothesis layer has no positional
    code, so a group's logits permute with its hypotheses. ``chunk`` bounds how many pairs go through the
    per-pair layers at once (inference; in eval mode the result is the same, since BatchNorm uses its
    running statistics).
    """

    def __init__(self, width: float = 1.0, in_channels: int = IN_CHANNELS, heads: int = 4, dropout: float = 0.0,
                 positions: str = "2d"):
        super().__init__()
        self.encoder = PairEncoder(width, in_channels, positions)
        dim = self.encoder.dim
        self.token_attention = nn.TransformerEncoderLayer(
            dim, heads, dim_feedforward=dim, dropout=dropout, batch_first=True
        )
        self.group_attention = nn.TransformerEncoderLayer(
            dim, heads, dim_feedforward=dim, dropout=dropout, batch_first=True
        )
        self.logit = nn.Linear(dim, 1)

    def forward(self, A, B, group_size: int, chunk: int | None = None):
        n = A.shape[0]
        if group_size < 1 or n % group_size:
            raise ValueError(f"batch of {n} pairs is not a whole number of groups of {group_size}")
        step = chunk or n
        feats = torch.cat([self.token_attention(self.encoder(A[s : s + step], B[s : s + step])).mean(1)
                           for s in range(0, n, step)])
        feats = self.group_attention(feats.reshape(n // group_size, group_size, -1))
        return self.logit(feats)[..., 0]
