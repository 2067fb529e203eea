"""The camera baseline's encoder: a 3-channel ResNet-18 on the front camera image, pooled to
tokens exactly like the radar encoder (no position embedding: the paper's baseline is a plain
ResNet-18, trained end to end in Stage 2 without Stage 1 alignment)."""
from __future__ import annotations

from typing import Literal

from torch import Tensor, nn

from .pooling import make_pool
from .resnet import resnet18


class CameraEncoder(nn.Module):
    def __init__(self, pool: Literal["avg", "xattn"] = "avg", grid: tuple[int, int] = (4, 4),
                 n_queries: int = 32) -> None:
        super().__init__()
        self.backbone = resnet18(3)
        self.pool = make_pool(pool, self.backbone.out_channels, grid, n_queries)
        self.dim = self.backbone.out_channels

    @property
    def n_tokens(self) -> int:
        return self.pool.n_tokens

    def forward(self, x: Tensor) -> Tensor:                  # (B, 3, H, W) → (B, T, 512)
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"CameraEncoder expects (B, 3, H, W) input, got {tuple(x.shape)}")
        return self.pool(self.backbone(x))
