"""`align` stage: Stage 1 radar-to-SigLIP alignment."""
from __future__ import annotations

from typing import Literal

from .base import Outputs, Section


class AlignConfig(Section):
    pool: Literal["avg", "xattn"] = "avg"
    output_norm: Literal["layernorm", "none"] = "layernorm"
    epochs: int = 4
    batch_size: int = 16
    lr: float = 1e-3
    seed: int = 0
    nproc: int = 1


class AlignOutputs(Outputs):
    metrics: dict[str, float]
