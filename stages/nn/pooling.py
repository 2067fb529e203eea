"""Turning a `layer4` feature map into tokens: adaptive average pooling to a grid, or a
cross-attention pool with learned queries (the paper's ablation). Shared by the radar and the
camera encoder."""
from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor, nn


class GridPool(nn.Module):
    """Adaptive average pool to `grid` = (rows, cols) → rows·cols tokens in row-major order.

    A map smaller than the grid (small demo geometries) is replicated, as adaptive pooling does.
    """

    def __init__(self, grid: tuple[int, int]) -> None:
        super().__init__()
        self.grid = (int(grid[0]), int(grid[1]))
        self.pool = nn.AdaptiveAvgPool2d(self.grid)

    @property
    def n_tokens(self) -> int:
        return self.grid[0] * self.grid[1]

    def forward(self, fmap: Tensor) -> Tensor:               # (B, D, h, w)
        return self.pool(fmap).flatten(2).transpose(1, 2)    # (B, rows·cols, D)


class CrossAttentionPool(nn.Module):
    """`n_queries` learned queries attend once over every cell of the feature map.

    Keys/values are layer-normalised map cells; position information is already in the features
    (the radar encoder adds its position embedding after layer2). The queries are a residual
    path, so at initialisation tokens differ even when attention is near uniform.
    """

    def __init__(self, dim: int = 512, n_queries: int = 32, heads: int = 8) -> None:
        super().__init__()
        self.queries = nn.Parameter(torch.randn(n_queries, dim) * 0.02)
        self.norm = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)

    @property
    def n_tokens(self) -> int:
        return self.queries.shape[0]

    def forward(self, fmap: Tensor) -> Tensor:               # (B, D, h, w)
        kv = self.norm(fmap.flatten(2).transpose(1, 2))      # (B, h·w, D)
        q = self.queries.unsqueeze(0).expand(fmap.shape[0], -1, -1)
        out, _ = self.attn(q, kv, kv, need_weights=False)
        return q + out                                       # (B, n_queries, D)


def make_pool(pool: Literal["avg", "xattn"], dim: int, grid: tuple[int, int],
              n_queries: int) -> GridPool | CrossAttentionPool:
    if pool == "avg":
        return GridPool(grid)
    if pool == "xattn":
        return CrossAttentionPool(dim, n_queries)
    raise ValueError(f"unknown pool {pool!r}: expected 'avg' or 'xattn'")
