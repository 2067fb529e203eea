"""The Stage 1 alignment head: Linear(H → d_SigLIP), mapping projector outputs onto the
teacher's feature space for the regression loss. It exists only during Stage 1 and is dropped
afterwards, so the projector itself stays in the VLM's embedding space."""
from __future__ import annotations

from torch import Tensor, nn


class AlignHead(nn.Module):
    def __init__(self, hidden: int, teacher_dim: int) -> None:
        super().__init__()
        self.proj = nn.Linear(hidden, teacher_dim)

    def forward(self, x: Tensor) -> Tensor:                  # (B, T, H) → (B, T, d_SigLIP)
        return self.proj(x)
