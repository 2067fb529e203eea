"""`finetune` stage: Stage 2 LoRA fine-tune of the frozen VLM on radar tokens."""
from __future__ import annotations

from typing import Literal

from .base import Outputs, Section


class FinetuneConfig(Section):
    encoder: Literal["radar", "camera"] = "radar"
    lora_r: int = 16
    epochs: int = 3
    batch_size: int = 16
    lr: float = 2e-4
    seed: int = 0
    nproc: int = 1


class FinetuneOutputs(Outputs):
    metrics: dict[str, float]
