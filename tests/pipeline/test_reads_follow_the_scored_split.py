"""What a stage reads follows what it uses: decode captions val and test, score reads the train
split (the prior) and the split it scores. A key that left val out would miss a val edit, and
score's head section would not find the val frames' objects (`score.split=val`)."""
from __future__ import annotations

from pipeline.config import load_config
from pipeline.registry import STAGES


def _reads(stage: str, *overrides: str) -> tuple[str, ...]:
    spec = next(s for s in STAGES if s.name == stage)
    return tuple(spec.reads(load_config("demo", overrides=list(overrides)).config))


def test_decode_reads_both_splits_it_captions():
    assert set(_reads("decode")) == {"val", "test"}


def test_score_reads_the_split_it_scores():
    assert set(_reads("score")) == {"train", "test"}
    assert set(_reads("score", "score.split=val")) == {"train", "val"}
