"""`simulate` stage (demo profile only): a K-RADAR-format tree written by the simulator."""
from __future__ import annotations

from typing import Literal

from .base import Outputs, Section


class SimulateConfig(Section):
    geometry: Literal["full", "demo", "test"] = "demo"
    frames_per_sequence: int = 40
    sequences: list[int] | None = None  # None: the paper's 19 (Table II)
    seed: int = 0


class SimulateOutputs(Outputs):
    sequences: list[int]
    n_frames: int
