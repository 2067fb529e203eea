"""`score` stage: caption-as-detection metrics per weather and sequence."""
from __future__ import annotations

from .base import ContentFile, Outputs, Section


class ScoreConfig(Section):
    predictions: ContentFile | None = None  # a predictions JSONL to score instead of decode's output
    bootstrap: int = 1000
    seed: int = 0


class ScoreOutputs(Outputs):
    overall: dict[str, float]
