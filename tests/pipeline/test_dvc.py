"""dvc.yaml: the committed file equals what the registry generates, and real `dvc repro` runs
generated stages (fixture stages, in a temp git + dvc repo)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.dvcgen import dvc_yaml, params_yaml
from pipeline.registry import DEFAULT_TABLE

REPO = Path(__file__).resolve().parents[2]
DVC = Path(sys.executable).with_name("dvc")


def test_committed_dvc_yaml_matches_the_registry():
    expected = dvc_yaml(DEFAULT_TABLE, REPO)
    assert (REPO / "dvc.yaml").read_text() == expected, \
        "dvc.yaml is out of date: run `pipeline dag --dvc --write` in the repo root"
    assert (REPO / "params.yaml").read_text() == params_yaml(DEFAULT_TABLE)


@pytest.mark.skipif(not DVC.exists(), reason="dvc is not installed beside this python")
def test_dvc_repro_runs_the_generated_stages(fx):
    import yaml

    root = fx.root
    sys.path.insert(0, str(root))
    try:
        from pipefx.table import TABLE

        (root / "dvc.yaml").write_text(dvc_yaml(TABLE, root))
        (root / "params.yaml").write_text(params_yaml(TABLE))
    finally:
        sys.path.remove(str(root))
    stages = yaml.safe_load((root / "dvc.yaml").read_text())["stages"]
    assert stages["captions"]["cmd"] == "pipeline run --only captions -c params.yaml"
    assert "pipefx/helper.py" in stages["captions"]["deps"]
    assert stages["captions"]["params"] == [{"params.yaml": ["captions"]}]

    bindir = root / "bin"
    bindir.mkdir()
    shim = bindir / "pipeline"
    shim.write_text(f"#!/bin/sh\nexec {sys.executable} -m pipeline \"$@\"\n")
    shim.chmod(0o755)
    env = {**fx.env, "PIPELINE_STORE": str(root / ".pipeline"),
           "PATH": f"{bindir}{os.pathsep}{os.environ['PATH']}", "DVC_NO_ANALYTICS": "1",
           "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t"}

    def sh(*cmd: str) -> str:
        proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, (cmd, proc.stdout, proc.stderr)
        return proc.stdout + proc.stderr

    sh("git", "init", "-q")
    sh(str(DVC), "init", "-q")
    out = sh(str(DVC), "repro")
    for name in ("ingest", "project", "captions", "score"):
        assert f"Running stage '{name}'" in out
    assert (root / ".pipeline" / "refs" / "score.json").is_file()
    again = sh(str(DVC), "repro")
    assert "Running stage" not in again
    # A param edit reruns exactly the touched stage and its downstream.
    params = root / "params.yaml"
    params.write_text(params.read_text().replace("top_k: 4", "top_k: 3"))
    edited = sh(str(DVC), "repro")
    assert "Running stage 'captions'" in edited and "Running stage 'score'" in edited
    assert "Running stage 'project'" not in edited
    shutil.rmtree(root / ".dvc" / "tmp", ignore_errors=True)
