"""`captions` stage: ground-truth prose and JSON captions per frame."""
from __future__ import annotations

from typing import Literal

from .base import Outputs, Section


class CaptionsConfig(Section):
    format: Literal["prose", "json"] = "json"
    top_k: int = 4
    max_range_m: float = 80.0
    max_abs_azimuth_deg: float = 53.0


class CaptionsOutputs(Outputs):
    format: str
    n_frames: int
