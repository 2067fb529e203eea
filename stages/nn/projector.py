"""The projector from encoder tokens to the VLM's embedding space (paper §III-B):
Linear(512→H) → GELU → Linear(H→H) → LayerNorm(H).

The output LayerNorm is switchable (`output_norm="none"`) because its absence is the paper's
central failure mode: un-normalised projector outputs (L2 norm ~18–207) dwarf the VLM's own
embedding rows (~unit norm), and the VLM learns to route around the radar tokens. At H = 2048
the layernorm projector has 5,251,072 parameters.
"""
from __future__ import annotations

from typing import Literal

from torch import Tensor, nn


class Projector(nn.Module):
    def __init__(self, in_dim: int = 512, hidden: int = 2048,
                 output_norm: Literal["layernorm", "none"] = "layernorm") -> None:
        super().__init__()
        if output_norm not in ("layernorm", "none"):
            raise ValueError(f"unknown output_norm {output_norm!r}: expected 'layernorm' or 'none'")
        self.fc1 = nn.Linear(in_dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, hidden)
        self.norm = nn.LayerNorm(hidden) if output_norm == "layernorm" else nn.Identity()

    def forward(self, tokens: Tensor) -> Tensor:             # (B, T, in_dim) → (B, T, H)
        return self.norm(self.fc2(self.act(self.fc1(tokens))))
