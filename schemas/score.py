"""`score` stage: caption-as-detection metrics per weather and sequence."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import ContentFile, Outputs, Section, Seed


class ScoreConfig(Section):
    # A predictions JSONL to score instead of decode's output (in the recipe by its content).
    predictions: ContentFile | None = None
    format: Literal["prose", "json"] | None = None  # None: decode's format, else captions'
    # The frames scored: val decides (every choice), test reports. A predictions file is scored
    # on every frame of this split (a frame it lacks is an empty prediction, "missing").
    split: Literal["val", "test"] = "test"
    # Bootstrap replicates for the CIs (0: no CIs). 4,000 puts a 95 % CI's bound within
    # ±0.5 % of the replicate distribution of where other draws would put it (decision 0248);
    # a bound whose Monte-Carlo interval still holds 0 is reported "at the edge".
    bootstrap: int = Field(4000, ge=0, le=1_000_000)
    ci_level: float = Field(0.95, gt=0, lt=1)
    seed: Seed = 0
    qualitative_per_weather: int = Field(2, ge=0, le=8)  # frames per weather in qualitative.png


class ScoreOutputs(Outputs):
    overall: dict[str, float | None]
    prior: dict[str, float | None]
    format: str
    n_frames: int
    parse_status: dict[str, int]            # ok | partial | failed | missing
    split: str = "test"
    ignored_lines: dict[str, int] = {}      # predictions lines not of the split: other_split, unknown
    swap_changed_fraction: dict[str, float] | None = None
    swap_verdict: str | None = None         # by the paired CI of the F1 drop (stages/score.py)
    prior_caption: str | None = None        # the prior baseline's caption (decision 0049)
    train_empty_rate: float | None = None   # share of train frames with an empty caption
    head: dict[str, float | None] | None = None  # the detect head's caption metrics (issue 13)
