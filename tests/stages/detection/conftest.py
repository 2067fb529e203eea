"""Fixtures of the detection tests (the artifacts are built in detect_fixture.py)."""
from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from detect_fixture import build_detect_fixture

if TYPE_CHECKING:
    from artifacts.view import Artifact


@pytest.fixture(autouse=True)
def _quiet_and_single_threaded(monkeypatch):
    import torch

    monkeypatch.setenv("PIPELINE_PROGRESS", "0")
    torch.set_num_threads(1)


@pytest.fixture
def detect_small(tmp_path) -> dict[str, Artifact]:
    return build_detect_fixture(tmp_path / "store")
