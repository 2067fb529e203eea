"""The radar encoder (paper §III-B): ResNet-18 over a (C, range, azimuth) map, C ∈ {5, 66},
with a PETR-style position embedding after layer2 and a token pool after layer4.

Input (B, C, R, A) → tokens (B, T, 512): T = grid rows·cols (avg pool, paper 4×4 = 16) or
`n_queries` (cross-attention pool, 32). At full geometry (256×107) layer2 is 32×14 and layer4
8×4, as in the paper; any smaller geometry works too (the stem and pools are size-agnostic), and
`output_stride` 8 gives a 4× smaller one the paper's 8×4 layer4 grid (decisions 0069, 0201):
`auto_output_stride` picks, per input shape, the paper's stride 32 wherever it leaves at least
the token grid's cells on each axis, and dilates only where it does not.
"""
from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor, nn

from .pooling import make_pool
from .resnet import resnet18


STRIDES = (32, 16, 8)  # ResNet-18's, then layer4 (and layer3) dilated instead of strided


def layer4_shape(input_shape: tuple[int, int], output_stride: int) -> tuple[int, int]:
    """The layer4 map's (rows, cols) for a (range, azimuth) input: every stride-2 step of the
    trunk (conv1, maxpool, layer2-4) rounds up, so it is ceil(size / stride) per axis."""
    return tuple(-(-int(n) // output_stride) for n in input_shape)


def auto_output_stride(input_shape: tuple[int, int], grid: tuple[int, int]) -> int:
    """The largest stride whose layer4 map has at least `grid` cells on each axis, so no token
    of the pool is a copy of another (full geometry 256×107: 32, the paper's network, 8×4 cells;
    demo 64×27: 8, 8×4 cells). A geometry too small for any (the 32×15 test one) gets 8."""
    for stride in STRIDES:
        rows, cols = layer4_shape(input_shape, stride)
        if rows >= grid[0] and cols >= grid[1]:
            return stride
    return STRIDES[-1]


class PositionEmbedding(nn.Module):
    """Normalised (range, azimuth) cell-centre coordinates in [0, 1] → 2-layer MLP → `dim` ch.

    The MLP is applied per cell (1×1 convolutions) and its output is *added* to the feature map,
    as PETR adds its 3-D position embedding to image features.
    """

    def __init__(self, dim: int = 128, hidden: int = 128) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Conv2d(2, hidden, 1), nn.ReLU(inplace=True),
                                 nn.Conv2d(hidden, dim, 1))

    @staticmethod
    def coordinates(h: int, w: int, device: torch.device, dtype: torch.dtype) -> Tensor:
        r = (torch.arange(h, device=device, dtype=dtype) + 0.5) / h
        a = (torch.arange(w, device=device, dtype=dtype) + 0.5) / w
        rr, aa = torch.meshgrid(r, a, indexing="ij")
        return torch.stack([rr, aa]).unsqueeze(0)            # (1, 2, h, w)

    def forward(self, fmap: Tensor) -> Tensor:
        coords = self.coordinates(fmap.shape[2], fmap.shape[3], fmap.device, fmap.dtype)
        return fmap + self.mlp(coords)


class RadarEncoder(nn.Module):
    def __init__(self, in_channels: int, pool: Literal["avg", "xattn"] = "avg",
                 grid: tuple[int, int] = (4, 4), n_queries: int = 32,
                 output_stride: int = 32) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.backbone = resnet18(in_channels, output_stride)
        self.pos_embed = PositionEmbedding(dim=128)          # layer2 has 128 channels
        self.pool = make_pool(pool, self.backbone.out_channels, grid, n_queries)
        self.dim = self.backbone.out_channels

    @property
    def n_tokens(self) -> int:
        return self.pool.n_tokens

    def feature_map(self, x: Tensor) -> Tensor:
        """The position-aware layer4 map (B, 512, ceil(R/s), ceil(A/s)), s = output stride."""
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"RadarEncoder expects (B, {self.in_channels}, R, A) input, "
                             f"got shape {tuple(x.shape)}")
        b = self.backbone
        x = b.layer2(b.layer1(b.stem(x)))
        x = self.pos_embed(x)
        return b.layer4(b.layer3(x))

    def forward(self, x: Tensor) -> Tensor:
        return self.pool(self.feature_map(x))
