"""bench/gpu_check.py runs its three parts through the pipeline's own code at a toy size on the
CPU and prints one JSON line (on a GPU, the same script runs the paper's sizes)."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_gpu_check_tiny_prints_one_json_line():
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PIPELINE_PROGRESS": "0"}
    proc = subprocess.run([sys.executable, "bench/gpu_check.py", "--tiny", "--device", "cpu"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1
    r = json.loads(lines[0])
    assert r["config"] == "tiny" and r["device"] == "cpu"
    for part in ("stage1_5ch", "stage1_66ch", "stage2"):
        assert 0 < r[part]["seconds_per_step"] < 300 and math.isfinite(r[part]["seconds_per_step"])
    assert r["stage2"]["train_tokens_per_s"] > 0 and r["stage2"]["trainable_params"] > 0
    assert r["decode"]["decode_tokens_per_s"] > 0 and r["decode"]["new_tokens"] == 4
    assert {"peak_gb", "wall_seconds", "build_seconds"} <= set(r)


def test_gpu_check_refuses_full_size_without_a_gpu():
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CUDA_VISIBLE_DEVICES": ""}
    proc = subprocess.run([sys.executable, "bench/gpu_check.py", "--device", "cpu"], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "no GPU" in proc.stderr
