"""Fixtures: a private copy of the fixture project (so tests can edit its code) and a helper
that runs the real `pipeline` CLI in a subprocess against it."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
FIXTURE = Path(__file__).with_name("fixture_project")


@dataclass
class FxProject:
    root: Path       # contains the `pipefx` package
    store: Path
    env: dict[str, str]

    def cmd(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "pipeline", *args]

    def run(self, *args: str, check: bool = True, **env: str) -> subprocess.CompletedProcess:
        proc = subprocess.run(self.cmd(*args), cwd=self.root, env={**self.env, **env},
                              capture_output=True, text=True, timeout=60)
        if check and proc.returncode != 0:
            raise AssertionError(f"pipeline {' '.join(args)} -> {proc.returncode}\n"
                                 f"stdout: {proc.stdout}\nstderr: {proc.stderr}")
        return proc

    def popen(self, *args: str, **env: str) -> subprocess.Popen:
        return subprocess.Popen(self.cmd(*args), cwd=self.root, env={**self.env, **env},
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def run_json(self, *args: str, **env: str) -> dict:
        return json.loads(self.run(*args, "--json", **env).stdout)

    def actions(self, *args: str, **env: str) -> dict[str, str]:
        return {s["name"]: s["action"] for s in self.run_json("run", *args, **env)["stages"]}

    def edit(self, module: str, old: str, new: str) -> None:
        path = self.root / "pipefx" / f"{module}.py"
        text = path.read_text()
        assert old in text, (module, old)
        st = path.stat()
        path.write_text(text.replace(old, new))
        # Make sure the (path, mtime_ns, size) cache sees the edit even on coarse clocks.
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))


@pytest.fixture
def fx(tmp_path: Path) -> FxProject:
    root = tmp_path / "proj"
    shutil.copytree(FIXTURE, root, ignore=shutil.ignore_patterns("__pycache__"))
    store = tmp_path / "store"
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PIPELINE_", "AWS_"))}
    env.update(PYTHONPATH=f"{root}{os.pathsep}{REPO}", PIPELINE_STAGES="pipefx.table:TABLE",
               PIPELINE_STORE=str(store), PIPELINE_PROGRESS="0", PYTHONDONTWRITEBYTECODE="1",
               OMP_NUM_THREADS="1")
    return FxProject(root, store, env)


@pytest.fixture
def variant_request(tmp_path: Path, monkeypatch):
    """make(package, files): a TableRequest over a stage table written from `files` (module
    name -> source) as the package `package`, with a fresh store; `pipeline table` and
    `pipeline compare` tests run variants of it in-process."""
    import textwrap

    from artifacts.store import Store
    from pipeline.registry import load_table
    from pipeline.table import TableRequest

    def make(package: str, files: dict[str, str]) -> TableRequest:
        pkg = tmp_path / "code" / package
        pkg.mkdir(parents=True)
        for name, text in files.items():
            (pkg / name).write_text(textwrap.dedent(text).lstrip())
        monkeypatch.syspath_prepend(str(tmp_path / "code"))
        monkeypatch.setenv("PIPELINE_STAGES", f"{package}:TABLE")
        monkeypatch.setenv("PIPELINE_PROGRESS", "0")
        return TableRequest(store=Store(tmp_path / "store"),
                            table=load_table(f"{package}:TABLE"))

    return make
