"""Session fixtures shared by the subprocess tests on the `test` profile: the profile is built
once (about a minute on 2 cores) and tests that damage a store work on copies of it."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def pipeline(*args: str, store: Path | None = None, prefix: tuple[str, ...] = (),
             script: Path | None = None, env: dict[str, str] | None = None,
             timeout: float = 600) -> subprocess.CompletedProcess:
    """Run the real CLI (`python -m pipeline ARGS [--store STORE]`) in a subprocess, under
    `prefix` (e.g. unshare), or through `script` (a wrapper that runs the pipeline module)."""
    full_env = {**os.environ, "PIPELINE_PROGRESS": "0", "PYTHONPATH": str(ROOT), **(env or {})}
    cmd = [*prefix, sys.executable, *([str(script)] if script else ["-m", "pipeline"]), *args]
    if store is not None:
        cmd += ["--store", str(store)]
    return subprocess.run(cmd, cwd=ROOT, env=full_env, capture_output=True, text=True,
                          timeout=timeout)


@dataclass
class BuiltStore:
    path: Path              # a store holding every stage of the `test` profile
    summary: dict           # the `run --json` output of the run that built it

    def copy(self, dest: Path) -> Path:
        """A private copy (hard links would share inodes, so damage would reach the original)."""
        shutil.copytree(self.path, dest, symlinks=True)
        return dest


@pytest.fixture(scope="session")
def built_test_store(tmp_path_factory) -> BuiltStore:
    store = tmp_path_factory.mktemp("built") / "store"
    proc = pipeline("run", "-c", "test", "--until", "score", "--json", store=store)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return BuiltStore(store, json.loads(proc.stdout))
