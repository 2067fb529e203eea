"""`lm_prior` stage (demo profile only): a small Qwen2.5-VL-class LM and tokenizer, pretrained
text-only on train-split captions, then frozen as the paper freezes Qwen."""
from __future__ import annotations

from .base import Outputs, Section


class LmPriorConfig(Section):
    enabled: bool = True
    steps: int = 300
    seed: int = 0


class LmPriorOutputs(Outputs):
    vocab_size: int
