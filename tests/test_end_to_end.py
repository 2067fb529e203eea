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
STAGES = ["simulate", "ingest", "project", "captions", "siglip_prior", "lm_prior", "teacher", "align",
          "detect", "detect_predict", "finetune", "decode", "score"]


def _pipeline(store: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PIPELINE_PROGRESS": "0", "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "pipeline", *args, "--store", str(store)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=1500)  # a loaded shared CI box


@pytest.fixture(scope="module")
def first_run(built_test_store):
    # The session's one build of the test profile (tests/conftest.py), shared with the store
    # robustness tests, which work on copies of it.
    return built_test_store.path, built_test_store.summary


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


def test_stage_inputs_are_what_the_runner_hands_a_stage(first_run):
    """`Pipeline.stage_inputs` (how bench/ runs a stage's code by hand): decode's per-sequence
    inputs show only the val and test sequences it reads, and ingest's data roots resolve."""
    from pipeline import api

    store, _ = first_run
    inputs = api.Pipeline("test", store=store).stage_inputs("decode")
    # the head too: the test profile's Stage 2 reads its set predictions (decision 0233)
    assert set(inputs) == {"ingest", "project", "captions", "align", "finetune", "lm_prior",
                           "detect"}
    assert set(inputs["ingest"].parts) == {"5", "18", "38"}   # not the train sequences 1, 2
    assert inputs["ingest"].roots and all(r.is_dir() for r in inputs["ingest"].roots)


# -- keys that follow what a stage reads; data identity by content; portable artifacts ----------
# (docs/store.md §1.3-1.4, decisions 0130-0131)

TRAINING = ["lm_prior", "siglip_prior", "teacher", "align", "detect", "finetune"]


def _actions(proc: subprocess.CompletedProcess) -> dict[str, dict]:
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {s["name"]: s for s in json.loads(proc.stdout)["stages"]}


def _explain(store: Path, *sets: str) -> dict[str, list[str]]:
    args = [a for s in sets for a in ("-s", s)]
    proc = _pipeline(store, "status", "-c", "test", "--json", *args)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return {s["name"]: [f"{c['kind']} {c['detail']}" for c in s["causes"]] if s["state"] != "fresh"
            else "fresh" for s in json.loads(proc.stdout)["stages"]}


def test_a_new_test_sequence_runs_no_training_stage(first_run):
    store, _ = first_run
    sim = json.loads(_pipeline(store, "show", "simulate", "-c", "test", "--json").stdout)
    old_parts = {n: (Path(sim["path"]) / "parts" / n / "info_label") for n in sim["partitions"]}
    before = {n: sorted((f.name, f.stat().st_ino, f.stat().st_mtime_ns) for f in d.iterdir())
              for n, d in old_parts.items()}
    sets = ["simulate.sequences=[1,2,5,18,38,42]", "ingest.split.test=[18,38,42]"]
    explained = _explain(store, *sets)
    for stage in TRAINING:
        assert explained[stage] == "fresh", (stage, explained[stage])
    assert "input ingest sequence 42: added" in explained["decode"]
    assert "input ingest sequence 42: added" in explained["detect_predict"]
    args = [a for s in sets for a in ("-s", s)]
    ran = _actions(_pipeline(store, "run", "-c", "test", "--json", *args))
    for stage in TRAINING:
        assert ran[stage]["action"] == "cached", stage
    for stage in ("simulate", "ingest", "project"):  # only the new sequence's partition
        assert ran[stage]["partitions"] == {"ran": 1, "cached": 5, "restored": 0}, stage
    assert ran["decode"]["action"] == ran["detect_predict"]["action"] == "ran"
    assert ran["score"]["action"] == "ran"
    # The other sequences' files are the very same files (hard links of their partitions).
    for n, d in old_parts.items():
        assert sorted((f.name, f.stat().st_ino, f.stat().st_mtime_ns) for f in d.iterdir()) \
            == before[n]


def test_dropping_a_test_sequence_leaves_training_fresh_but_a_train_edit_does_not(first_run):
    store, _ = first_run
    dropped = _explain(store, "ingest.split.test=[18]")
    assert all(dropped[s] == "fresh" for s in TRAINING), dropped
    assert "input ingest sequence 38: removed" in dropped["decode"]
    assert "input project sequence 38: removed" in dropped["score"]
    assert "input project sequence 38: removed" in dropped["detect_predict"]
    train_edit = _explain(store, "ingest.split.train=[1]", "ingest.split.test=[2,18,38]")
    for stage in ("align", "detect", "finetune", "lm_prior"):
        assert train_edit[stage] != "fresh", stage
    assert any("sequence 2: removed" in c for c in train_edit["align"]), train_edit["align"]


def _kradar(root: Path) -> list[str]:
    return ["-s", "ingest.source=kradar", "-s", f"ingest.roots=[{root}]",
            "-s", "ingest.geometry=test"]


def test_ingest_follows_the_content_of_kradar_files_not_their_path(first_run, tmp_path):
    import shutil

    store, _ = first_run
    sim = json.loads(_pipeline(store, "show", "simulate", "-c", "test", "--json").stdout)
    one, two = tmp_path / "mnt1" / "kradar", tmp_path / "mnt2" / "kradar"
    shutil.copytree(Path(sim["path"]) / "parts", one)
    shutil.copytree(one, two)
    for d in (one, two):
        for p in d.rglob("*"):
            p.chmod(0o755 if p.is_dir() else 0o644)
    kstore = tmp_path / "kstore"
    ran = _actions(_pipeline(kstore, "run", "-c", "test", "--until", "ingest", "--json",
                             *_kradar(one)))
    key = ran["ingest"]["key"]
    # The same data at another mount point: the same key, so nothing to recompute.
    st = json.loads(_pipeline(kstore, "status", "-c", "test", "--json", *_kradar(two)).stdout)
    ingest = {s["name"]: s for s in st["stages"]}["ingest"]
    assert (ingest["key"], ingest["state"]) == (key, "fresh")
    # K-RADAR labels are revised in place: an edited label makes ingest stale, naming the file.
    label = sorted((one / "1" / "info_label").iterdir())[0]
    label.write_text(label.read_text() + "\n")
    proc = _pipeline(kstore, "status", "-c", "test", "--explain", *_kradar(one))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert any(ln.startswith("ingest") and "stale" in ln for ln in lines), proc.stdout
    assert f"1/info_label/{label.name}: content changed" in proc.stdout, proc.stdout


@pytest.fixture(scope="module")
def second_store(built_test_store):
    """The same config built again in a store at another path (tests/conftest.py)."""
    store, summary = built_test_store.twin
    return store, {s["name"]: s for s in summary["stages"]}


def _files(store: Path, keys: dict[str, str]) -> dict[str, bytes]:
    out = {}
    for stage, key in keys.items():
        base = store / "objects" / stage / key
        for p in sorted(base.rglob("*")):
            if p.is_file() and p.name != "manifest.json":  # created/seconds differ, by design
                out[str(p.relative_to(store))] = p.read_bytes()
    return out


def test_same_key_same_bytes_in_two_stores(first_run, second_store, built_test_store):
    store, summary = first_run
    other, ran = second_store
    keys = {s["name"]: s["key"] for s in summary["stages"]}
    assert {n: s["key"] for n, s in ran.items()} == keys
    a, b = _files(store, keys), _files(other, keys)
    assert a.keys() == b.keys() and len(a) > 50
    differing = [p for p in a if a[p] != b[p]]
    assert not differing, differing[:5]
    for blob in b.values():
        assert not any(str(p).encode() in blob for p in built_test_store.built_at)


def test_a_pulled_store_works_after_its_source_is_gone(second_store, tmp_path):
    import shutil

    source, _ = second_store
    remote, fresh = tmp_path / "remote", tmp_path / "fresh"
    assert _pipeline(source, "push", "--remote", str(remote), "-c", "test").returncode == 0
    pulled = _pipeline(fresh, "pull", "--remote", str(remote), "-c", "test")
    assert pulled.returncode == 0, pulled.stderr
    shutil.rmtree(source)
    again = _actions(_pipeline(fresh, "run", "-c", "test", "--force", "--only", "project",
                               "--json"))
    assert again["project"]["action"] == "ran"
    assert _pipeline(fresh, "verify").returncode == 0
