"""`decode` stage: greedy generation on the test split, plus the swap test."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import BatchSize, Outputs, Precision, Section, Seed


class DecodeConfig(Section):
    max_new_tokens: int = Field(96, ge=1, le=32_768)
    batch_size: BatchSize = 128  # 1.5x the captions/s of 32, the same captions (decision 0234)
    swap_test: bool = True   # also decode with radar tokens replaced by zeros and by noise
    seed: Seed = 0  # of the swap test's noise
    # auto: the precision `finetune` trained the LM in, where the hardware has bf16 units (bf16 +
    # eager attention on a bf16 CPU: 1.18x the captions/s, decision 0238; lm_precision)
    precision: Precision = "auto"
    # The splits captioned (and in decode's key): both, so `-s score.split=val` reruns only
    # score; `pipeline sweep` captions only its test sequences (decision 0210).
    splits: list[Literal["val", "test"]] = Field(default_factory=lambda: ["val", "test"],
                                                 min_length=1, max_length=2)


class DecodeOutputs(Outputs):
    format: str
    n_frames: int
    no_input_frames: int = 0            # test frames without readable sensor data: empty text
    token_norm_projector: float = 0.0   # mean L2 norm of the projected radar tokens (test split)
    token_norm_embedding: float = 0.0   # mean L2 norm of the VLM's input-embedding rows
    files: list[str] = []
    splits: list[str] = ["val", "test"]  # the splits captioned
