"""Empty is an error (issue 17): `ingest` on the `test` profile, as real subprocesses, stops
naming the cause on an empty root, on a root whose every frame is quarantined (with the
geometry hint) and on a split sequence without a usable frame; never a traceback."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _pipeline(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PIPELINE_PROGRESS": "0", "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("kradar") / "tree"
    proc = _pipeline("simulate", str(out), "--geometry", "test",
                     "--frames", "2", "--sequences", "1,2,5,18,38")
    assert proc.returncode == 0, proc.stderr
    return out


def _ingest(store: Path, root: Path, *sets: str) -> subprocess.CompletedProcess:
    args = ["-s", "ingest.source=kradar", "-s", f"ingest.roots=[{root}]"]
    for s in sets:
        args += ["-s", s]
    return _pipeline("run", "-c", "test", "--until", "ingest", "--store", str(store), *args)


def _fails_with(proc: subprocess.CompletedProcess, *fragments: str) -> None:
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    for f in fragments:
        assert f in proc.stderr, (f, proc.stderr)


def test_empty_root(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    _fails_with(_ingest(tmp_path / "store", empty), f"no K-RADAR sequence under {empty}",
                "check ingest.roots")


def test_every_frame_quarantined_hints_at_the_geometry(tree, tmp_path):
    # ingest.geometry unset on K-RADAR roots means "full"; this tree has the test geometry.
    _fails_with(_ingest(tmp_path / "store", tree), "every frame was quarantined (10 of 10",
                "set ingest.geometry=test")
    ok = _ingest(tmp_path / "store", tree, "ingest.geometry=test")
    assert ok.returncode == 0, ok.stderr


def test_split_sequence_without_a_usable_frame(tree, tmp_path):
    root = tmp_path / "tree"
    shutil.copytree(tree, root)
    for label in (root / "5" / "info_label").iterdir():
        label.unlink()
    _fails_with(_ingest(tmp_path / "store", root, "ingest.geometry=test"),
                f"sequence 5 (split val) at {root / '5'} has no frame: no label files")
    shutil.rmtree(root / "5")
    _fails_with(_ingest(tmp_path / "store", root, "ingest.geometry=test"),
                "split val lists sequences [5], none of which is under the roots")
