"""`vlm`: the frozen language model every Stage-2-side stage shares (read by lm_prior, align,
finetune, decode). Not a stage of its own: a config section several stages read."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Section


class VlmConfig(Section):
    # local Qwen2.5-VL directory, loaded offline (paper); None = lm_prior's
    path: str | None = None
    # must equal the model's text hidden size (2048 for Qwen2.5-VL-3B)
    hidden_size: int = Field(128, ge=1, le=65_536)
    dtype: Literal["float32", "bfloat16", "float16"] = "float32"
