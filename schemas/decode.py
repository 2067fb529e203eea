"""`decode` stage: greedy generation on the test split, plus the swap test."""
from __future__ import annotations

from .base import Outputs, Section


class DecodeConfig(Section):
    max_new_tokens: int = 96
    batch_size: int = 32
    swap_test: bool = True


class DecodeOutputs(Outputs):
    format: str
    n_frames: int
