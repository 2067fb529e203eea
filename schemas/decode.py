"""`decode` stage: greedy generation on the test split, plus the swap test."""
from __future__ import annotations

from .base import Outputs, Section


class DecodeConfig(Section):
    max_new_tokens: int = 96
    batch_size: int = 32
    swap_test: bool = True   # also decode with radar tokens replaced by zeros and by noise
    seed: int = 0            # of the swap test's noise


class DecodeOutputs(Outputs):
    format: str
    n_frames: int
    token_norm_projector: float = 0.0   # mean L2 norm of the projected radar tokens (test split)
    token_norm_embedding: float = 0.0   # mean L2 norm of the VLM's input-embedding rows
    files: list[str] = []
