"""Run the real `pipeline` CLI in a subprocess (the subprocess tests on the `test` profile)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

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
