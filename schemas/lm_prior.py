"""`lm_prior` stage (demo profile only): a small Qwen2.5-VL-class LM and tokenizer, pretrained
text-only on train-split captions, then frozen as the paper freezes Qwen."""
from __future__ import annotations

from pydantic import Field, ValidationInfo, field_validator

from .base import BatchSize, LearningRate, Outputs, Section, Seed, Steps


class LmPriorConfig(Section):
    enabled: bool = True
    steps: Steps = 250
    seed: Seed = 0
    # BPE target; captions need few pieces, a small softmax is fast
    vocab_size: int = Field(512, ge=64, le=1_000_000)
    layers: int = Field(4, ge=1, le=256)
    heads: int = Field(4, ge=1, le=256)
    # grouped-query attention, as Qwen2.5-VL-3B (16 heads, 2 KV heads)
    kv_heads: int = Field(2, ge=1, le=256)
    batch_size: BatchSize = 32
    lr: LearningRate = 2e-3

    @field_validator("kv_heads")
    @classmethod
    def _heads_divide(cls, kv_heads: int, info: ValidationInfo) -> int:
        heads = info.data.get("heads")
        if heads is not None and heads % kv_heads:
            raise ValueError(f"must divide heads ({heads})")
        return kv_heads


class LmPriorOutputs(Outputs):
    vocab_size: int
    n_params: int = 0
    metrics: dict[str, float] = {}
