"""Shared fixtures: one small simulated tree and one full-geometry tesseract per session."""
from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("PIPELINE_PROGRESS", "0")

SEQS = [11, 21, 38]
FRAMES = 4


@pytest.fixture(scope="session")
def sim_tree(tmp_path_factory):
    """A 'test'-geometry K-RADAR tree of three sequences and its simulator summary."""
    from stages.kradar.simulator import simulate_tree

    root = tmp_path_factory.mktemp("kradar") / "tree"
    summary = simulate_tree(root, "test", SEQS, FRAMES, seed=3)
    return root, summary


@pytest.fixture(scope="session")
def full_tesseract(tmp_path_factory):
    """One full-geometry (64, 256, 37, 107) float64 file. Written with deflate level 0 (stored
    blocks, still a miCOMPRESSED zlib stream) so the fixture costs ~1 s, not ~5 s; the real
    compressed path is exercised on the small geometries and by bench/project.py."""
    from stages.kradar.matfile import write_arrdrea

    rng = np.random.default_rng(0)
    a = rng.random((107, 37, 256, 64), dtype=np.float32).astype(np.float64)
    a *= 3e12
    a[5, 18, 40, 30] = 7e16  # one strong target: azimuth index 5, range bin 40, Doppler 30
    path = tmp_path_factory.mktemp("full") / "tesseract_00001.mat"
    write_arrdrea(path, a.transpose(3, 2, 1, 0), level=0)
    return path
