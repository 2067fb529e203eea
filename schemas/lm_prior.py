"""`lm_prior` stage (demo profile only): a small Qwen2.5-VL-class LM and tokenizer, pretrained
text-only on train-split captions, then frozen as the paper freezes Qwen."""
from __future__ import annotations

from .base import Outputs, Section


class LmPriorConfig(Section):
    enabled: bool = True
    steps: int = 250
    seed: int = 0
    vocab_size: int = 512      # BPE target; captions need few pieces, a small softmax is fast
    layers: int = 4
    heads: int = 4
    kv_heads: int = 2          # grouped-query attention, as Qwen2.5-VL-3B (16 heads, 2 KV heads)
    batch_size: int = 32
    lr: float = 2e-3


class LmPriorOutputs(Outputs):
    vocab_size: int
    n_params: int = 0
    metrics: dict[str, float] = {}
