"""Shared fixtures for the Stage 2 tests: one tiny pretrained-format VLM directory per session."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
os.environ.setdefault("PIPELINE_PROGRESS", "0")


@pytest.fixture(scope="session", autouse=True)
def _threads():
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_vlm(tmp_path_factory):
    """(root, captions artifact, records, lm_prior artifact): a few-step lm_prior run on
    synthetic captions, i.e. a real saved model + tokenizer directory."""
    from stage2_synth import captions_artifact

    from artifacts.view import Artifact
    from schemas.captions import CaptionsConfig
    from schemas.lm_prior import LmPriorConfig
    from schemas.vlm import VlmConfig
    from stages import lm_prior

    root = tmp_path_factory.mktemp("stage2")
    cap, records = captions_artifact(root / "captions", 48, 16, "json")
    # Text-only (fast); the VLM-pretrained prior has its own tests (test_lm_prior_vision.py)
    # and the test profile's end-to-end run fine-tunes on it.
    cfg = LmPriorConfig(steps=30, vocab_size=384, layers=2, batch_size=16, vision=False)
    outputs = lm_prior.run(cfg, {"captions": cap}, root / "lm_prior", root / "scratch",
                           vlm=VlmConfig(hidden_size=64), captions=CaptionsConfig())
    art = Artifact("lm_prior", "l" * 64, root / "lm_prior", {"outputs": outputs})
    return root, cap, records, art
