"""Fixtures of the Stage 1 tests; the artifacts are built by align_fixture.py (a uniquely named
module, so that test files import it unambiguously whichever test directories run together)."""
from __future__ import annotations

import pytest

from artifacts.view import Artifact
from align_fixture import build_fixture


@pytest.fixture(autouse=True)
def _quiet_and_single_threaded(monkeypatch):
    import torch

    monkeypatch.setenv("PIPELINE_PROGRESS", "0")
    torch.set_num_threads(1)


@pytest.fixture
def artifacts_small(tmp_path) -> dict[str, Artifact]:
    return build_fixture(tmp_path / "store")
