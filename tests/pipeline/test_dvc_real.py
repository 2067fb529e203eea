"""Real `dvc repro` over the committed dvc.yaml and the real stages (simulate -> ingest ->
captions) in a throwaway copy of the project, with the tiny `test` profile as params.yaml."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DVC = Path(sys.executable).with_name("dvc")


@pytest.mark.skipif(not DVC.exists(), reason="dvc is not installed beside this python")
def test_dvc_repro_runs_the_real_stages(tmp_path):
    root = tmp_path / "project"
    root.mkdir()
    for pkg in ("pipeline", "stages", "schemas", "artifacts"):
        shutil.copytree(REPO / pkg, root / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "dvc.yaml", root / "dvc.yaml")
    # DVC needs every params section in params.yaml: the demo profile, shrunk to a few frames.
    params = (REPO / "params.yaml").read_text()
    for old, new in (("geometry: demo ", "geometry: test "), ("frames_per_sequence: 40",
                     "frames_per_sequence: 3"), ("sequences: null ", "sequences: [1, 5, 18] ")):
        assert old in params, old
        params = params.replace(old, new)
    (root / "params.yaml").write_text(params)
    bindir = tmp_path / "bin"
    bindir.mkdir()
    shim = bindir / "pipeline"
    shim.write_text(f"#!/bin/sh\nexec {sys.executable} -m pipeline \"$@\"\n")
    shim.chmod(0o755)
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ['PATH']}",
           "PYTHONPATH": str(root), "PIPELINE_PROGRESS": "0", "DVC_NO_ANALYTICS": "1",
           "PIPELINE_STORE": str(root / ".pipeline"),
           "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t"}
    env.pop("PIPELINE_STAGES", None)

    def sh(*cmd: str) -> str:
        proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, (cmd, proc.stdout[-2000:], proc.stderr[-2000:])
        return proc.stdout + proc.stderr

    sh("git", "init", "-q")
    sh(str(DVC), "init", "-q")
    out = sh(str(DVC), "repro", "captions")
    for name in ("simulate", "ingest", "captions"):
        assert f"Running stage '{name}'" in out
    assert (root / ".pipeline" / "refs" / "captions.json").is_file()
    assert "Running stage" not in sh(str(DVC), "repro", "captions")
    # A params edit of one stage reruns it and what depends on it, nothing upstream.
    params = root / "params.yaml"
    params.write_text(params.read_text().replace("top_k: 4", "top_k: 3"))
    edited = sh(str(DVC), "repro", "captions")
    assert "Running stage 'captions'" in edited and "Running stage 'ingest'" not in edited
