"""The Stage 1 heads on the projector's outputs. `AlignHead`: Linear(H → d_SigLIP), mapping them
onto the teacher's feature space for the regression loss. `PositionHead` (optional, decision
0230): Linear(H → 3), each token's [object-present logit, azimuth, range] for the position loss.
Both exist only during Stage 1 and are dropped afterwards, so the projector itself stays in the
VLM's embedding space."""
from __future__ import annotations

from torch import Tensor, nn


class AlignHead(nn.Module):
    def __init__(self, hidden: int, teacher_dim: int) -> None:
        super().__init__()
        self.proj = nn.Linear(hidden, teacher_dim)

    def forward(self, x: Tensor) -> Tensor:                  # (B, T, H) → (B, T, d_SigLIP)
        return self.proj(x)


class PositionHead(nn.Module):
    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.proj = nn.Linear(hidden, 3)

    def forward(self, x: Tensor) -> Tensor:                  # (B, T, H) → (B, T, 3)
        return self.proj(x)
