"""`vlm`: the frozen language model every Stage-2-side stage shares (read by lm_prior, align,
finetune, decode). Not a stage of its own: a config section several stages read."""
from __future__ import annotations

from typing import Literal

from .base import Section


class VlmConfig(Section):
    path: str | None = None  # local Qwen2.5-VL directory, loaded offline (paper); None = lm_prior's
    hidden_size: int = 128   # must equal the model's text hidden size (2048 for Qwen2.5-VL-3B)
    dtype: Literal["float32", "bfloat16", "float16"] = "float32"
