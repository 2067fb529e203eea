"""`ingest` stage: the frame index (frames.jsonl) with quarantine of bad frames."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from .base import Outputs, Section, SequenceId

PAPER_TRAIN = [1, 2, 3, 4, 6, 8, 9, 11, 14, 21, 28, 47]
PAPER_VAL = [5, 7, 23]
PAPER_TEST = [18, 38, 42, 46]
# The demo trains on 48 more simulated sequences (seeded road, light, weather and density): with
# the paper's 12 alone every model learns "this kind of scene has this many objects" instead of
# counting them (decision 0068). The paper profile lists the paper's split explicitly.
# Two of them, both heavy snow, are val instead (decision 0222): see DEMO_EXTRA_VAL.
DEMO_VAL_FROM_TRAIN = [118, 130]
DEMO_EXTRA_TRAIN = [s for s in range(101, 149) if s not in DEMO_VAL_FROM_TRAIN]
# Simulated val and test extras (fixed conditions, stages/kradar/scene.py): with the paper's four
# test routes alone a weather is one sequence, and a CI over frames of one route says nothing
# about the weather; test gets 3 sequences per test weather (decision 0110). Val gets 301-306
# and two seeded heavy-snow sequences, so that heavy snow, the train weather with the most
# invisible objects, has 3 val sequences to be judged on (decision 0222): 11 in all.
DEMO_EXTRA_VAL = list(range(301, 307)) + DEMO_VAL_FROM_TRAIN
DEMO_EXTRA_TEST = list(range(201, 209))
# The paper's held-out weathers: never in Stage 1 or Stage 2 training (nor in val, which decides).
HELDOUT_WEATHERS = ["fog", "lightsnow"]
Weather = Literal["normal", "overcast", "fog", "rain", "sleet", "lightsnow", "heavysnow"]


class SplitConfig(Section):
    train: list[SequenceId] = Field(default_factory=lambda: PAPER_TRAIN + DEMO_EXTRA_TRAIN)
    val: list[SequenceId] = Field(default_factory=lambda: PAPER_VAL + DEMO_EXTRA_VAL)
    test: list[SequenceId] = Field(default_factory=lambda: PAPER_TEST + DEMO_EXTRA_TEST)

    @model_validator(mode="after")
    def _disjoint(self) -> "SplitConfig":
        seen: dict[int, str] = {}
        for split in ("train", "val", "test"):
            for seq in getattr(self, split):
                if seq in seen:
                    raise ValueError(f"sequence {seq} is in both split.{seen[seq]} "
                                     f"and split.{split}")
                seen[seq] = split
        return self

    def of(self, seq: int) -> str | None:
        for split in ("train", "val", "test"):
            if seq in getattr(self, split):
                return split
        return None


class IngestConfig(Section):
    source: Literal["sim", "kradar"] = "sim"
    # K-RADAR root folders (source: kradar). Where the data is, not what it is: no key holds
    # them; the data's content identity does (two mount points share keys; docs/store.md §1.3).
    roots: list[str] = Field(default_factory=list, json_schema_extra={"recipe": "location"})
    # A sequence's key holds its own split, not the lists (docs/store.md §1.3).
    split: SplitConfig = Field(default_factory=SplitConfig, json_schema_extra={"recipe": "sequences"})
    # Weathers a train or val sequence may not have: ingest fails naming the sequence.
    heldout_weathers: list[Weather] = Field(default_factory=lambda: list(HELDOUT_WEATHERS))
    on_bad_frame: Literal["quarantine", "fail"] = "quarantine"
    # Tesseract geometry to expect; None: the simulate artifact's (sim) or "full" (kradar).
    geometry: Literal["full", "demo", "test"] | None = None
    # radar above LiDAR; not in the calibration file (DPFT uses 0)
    dz_m: float = Field(0.7, ge=-10, le=10)


class IngestOutputs(Outputs):
    n_frames: int
    geometry: str
    n_quarantined: int              # quarantine.jsonl entries (dropped frames and sensor faults)
    # frames kept in frames.jsonl with a bad tesseract / camera file (their `faults`)
    sensor_faults: dict[str, int] = {}
    splits: dict[str, int]          # frames per split
    sequences: list[int]            # sequences indexed
    missing_sequences: list[int]    # in the split config but in no root
