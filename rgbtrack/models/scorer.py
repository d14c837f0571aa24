"""FoundationPose's pose scorer: ranks the L pose hypotheses of one observation against each other."""

from torch import nn

from rgbtrack.models.trunk import PairEncoder


class ScoreNet(nn.Module):
    """Hypothesis scorer: PairEncoder, attention over each pair's tokens, then across its group.

    forward(A, B (N, C_in, S, S), group_size L) -> logits (G, L), N = G * L, where the L consecutive pairs
    of a group are the hypotheses of one observation. The cross-hypothesis layer has no positional code, so
    a group's logits permute with its hypotheses.
    """

    def __init__(self, width: float = 1.0, in_channels: int = 6, heads: int = 4, dropout: float = 0.0):
        super().__init__()
        self.encoder = PairEncoder(width, in_channels)
        dim = self.encoder.dim
        self.token_attention = nn.TransformerEncoderLayer(
            dim, heads, dim_feedforward=dim, dropout=dropout, batch_first=True
        )
        self.group_attention = nn.TransformerEncoderLayer(
            dim, heads, dim_feedforward=dim, dropout=dropout, batch_first=True
        )
        self.logit = nn.Linear(dim, 1)

    def forward(self, A, B, group_size: int):
        n = A.shape[0]
        if group_size < 1 or n % group_size:
            raise ValueError(f"batch of {n} pairs is not a whole number of groups of {group_size}")
        feats = self.token_attention(self.encoder(A, B)).mean(1)
        feats = self.group_attention(feats.reshape(n // group_size, group_size, -1))
        return self.logit(feats)[..., 0]
