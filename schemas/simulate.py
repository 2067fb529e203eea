"""`simulate` stage (demo profile only): a K-RADAR-format tree written by the simulator."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Count, Outputs, Procs, Section, Seed, SequenceId


class SimulateConfig(Section):
    geometry: Literal["full", "demo", "test"] = "demo"
    frames_per_sequence: Count = 40
    # Frames of each sequence outside Table II (the demo's extra train ones), so more scenes can
    # cost no more frames; None: frames_per_sequence. 48 × 20 lost to 48 × 40 (decision 0068).
    extra_frames_per_sequence: Count | None = None
    # None: the paper's 19 (Table II) + the demo's extras. Not in a sequence's own key: adding a
    # sequence simulates only that one (docs/store.md §1.3).
    sequences: list[SequenceId] | None = Field(None, json_schema_extra={"recipe": "sequences"})
    # Keep every n-th 10 Hz frame: the demo's few frames then span a longer drive (more
    # objects entering and leaving), which a model needs to learn counts from radar.
    frame_stride: int = Field(5, ge=1, le=10_000)
    seed: Seed = 0
    label_version: Literal["v1.0", "v1.0-short", "v1.1", "v2.0", "v2.0-oneline", "v2.1"] = "v1.0"
    workers: Procs = 2  # parallel processes (sequences); the files do not depend on it


class SimulateOutputs(Outputs):
    sequences: list[int]
    n_frames: int
    geometry: str


def simulated_sequences(cfg: SimulateConfig) -> list[int]:
    """The sequences a simulate config writes: its list, else the paper's 19 (Table II) and the
    demo's extra train, val and test sequences (as stages.kradar.simulator.simulate_tree).
    Static, so keys are computed without importing the simulator."""
    from .ingest import (DEMO_EXTRA_TEST, DEMO_EXTRA_TRAIN, DEMO_EXTRA_VAL, PAPER_TEST,
                         PAPER_TRAIN, PAPER_VAL)

    if cfg.sequences is not None:
        return sorted(set(cfg.sequences))
    return sorted(PAPER_TRAIN + PAPER_VAL + PAPER_TEST + DEMO_EXTRA_TRAIN + DEMO_EXTRA_VAL
                  + DEMO_EXTRA_TEST)
