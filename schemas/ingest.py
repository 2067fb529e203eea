"""`ingest` stage: the frame index (frames.jsonl) with quarantine of bad frames."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Outputs, Section

PAPER_TRAIN = [1, 2, 3, 4, 6, 8, 9, 11, 14, 21, 28, 47]
PAPER_VAL = [5, 7, 23]
PAPER_TEST = [18, 38, 42, 46]


class SplitConfig(Section):
    train: list[int] = Field(default_factory=lambda: list(PAPER_TRAIN))
    val: list[int] = Field(default_factory=lambda: list(PAPER_VAL))
    test: list[int] = Field(default_factory=lambda: list(PAPER_TEST))


class IngestConfig(Section):
    source: Literal["sim", "kradar"] = "sim"
    roots: list[str] = Field(default_factory=list)  # K-RADAR root folders (source: kradar)
    split: SplitConfig = Field(default_factory=SplitConfig)
    on_bad_frame: Literal["quarantine", "fail"] = "quarantine"


class IngestOutputs(Outputs):
    n_frames: int
