"""The whole pipeline, simulate -> score, on the tiny `test` profile in a real subprocess:
every stage runs, the report is written, and a second run is entirely cached."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = ["simulate", "ingest", "project", "captions", "lm_prior", "siglip_prior", "teacher", "align",
          "finetune", "decode", "score"]


def _pipeline(store: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PIPELINE_PROGRESS": "0", "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "pipeline", *args, "--store", str(store)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    store = tmp_path_factory.mktemp("store")
    proc = _pipeline(store, "run", "-c", "test", "--until", "score", "--json")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return store, json.loads(proc.stdout)


def test_every_stage_runs_and_the_report_is_written(first_run):
    store, summary = first_run
    assert [s["name"] for s in summary["stages"]] == STAGES
    assert {s["action"] for s in summary["stages"]} == {"ran"}
    shown = _pipeline(store, "show", "score", "-c", "test", "--json")
    path = Path(json.loads(shown.stdout)["path"])
    for name in ("scores.json", "report.md", "weather.png", "qualitative.png"):
        assert (path / name).stat().st_size > 0, name
    scores = json.loads((path / "scores.json").read_text())
    assert scores["overall"]["n_frames"] == 12          # test split: 2 sequences x 6 frames
    assert set(scores["per_weather"]) == {"normal", "fog"}
    assert "prior" in scores["baselines"]
    assert set(scores["swap_test"]) >= {"changed_fraction_zeros", "changed_fraction_noise"}
    assert _pipeline(store, "verify").returncode == 0


def test_second_run_is_all_cached_and_status_fresh(first_run):
    store, _ = first_run
    again = _pipeline(store, "run", "-c", "test", "--until", "score", "--json")
    assert again.returncode == 0, again.stderr[-2000:]
    assert {s["action"] for s in json.loads(again.stdout)["stages"]} == {"cached"}
    status = json.loads(_pipeline(store, "status", "-c", "test", "--json").stdout)
    assert {s["state"] for s in status["stages"]} == {"fresh"}
