"""The runner through the real CLI, on fixture stages: caching, staleness and its causes,
failures, crash recovery and concurrent runs (issue 2, "Must show")."""
from __future__ import annotations

import json
import signal
import time

ALL = {"ingest", "project", "captions", "score"}


def test_noop_rerun_reports_every_stage_cached(fx):
    first = fx.run_json("run")
    assert [s["action"] for s in first["stages"]] == ["ran"] * 4
    assert first["stages"][1]["partitions"] == {"ran": 3, "cached": 0, "restored": 0}
    second = fx.run_json("run", "--until", "score")
    assert [s["action"] for s in second["stages"]] == ["cached"] * 4
    assert [s["key"] for s in second["stages"]] == [s["key"] for s in first["stages"]]
    assert second["stages"][1]["partitions"] == {"ran": 0, "cached": 3, "restored": 0}


def test_noop_run_imports_nothing_heavy(fx):
    fx.run("run")
    probe = ("import runpy, sys\nsys.argv = ['pipeline', 'run']\n"
             "try:\n    runpy.run_module('pipeline', run_name='__main__')\n"
             "except SystemExit as e:\n    assert not e.code, e.code\n"
             "print(sorted(m for m in ('torch', 'transformers', 'dask', 'zarr', 'numpy', "
             "'matplotlib', 'fsspec') if m in sys.modules))")
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", probe], cwd=fx.root, env=fx.env,
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_config_edit_marks_exactly_that_stage_and_downstream(fx):
    fx.run("run")
    report = json.loads(fx.run("status", "--json", "-s", "captions.top_k=3").stdout)
    by = {s["name"]: s for s in report["stages"]}
    assert by["ingest"]["state"] == by["project"]["state"] == "fresh"
    assert by["captions"]["state"] == "stale"
    assert by["captions"]["causes"] == [{"kind": "config", "detail": "captions.top_k: 4 -> 3"}]
    assert by["score"]["state"] == "stale"
    assert [c["kind"] for c in by["score"]["causes"]] == ["input"]
    assert by["score"]["causes"][0]["detail"].startswith("captions: ")
    explain = fx.run("status", "--explain", "-s", "captions.top_k=3").stdout
    assert "captions.top_k: 4 -> 3" in explain
    acts = fx.actions("-s", "captions.top_k=3")
    assert acts == {"ingest": "cached", "project": "cached", "captions": "ran", "score": "ran"}
    # The ref now points at top_k=3: going back explains the reverse change.
    back = json.loads(fx.run("status", "--json").stdout)["stages"][2]
    assert back["state"] == "fresh"  # the top_k=4 artifact is still committed


def test_code_edits_cosmetic_vs_logic(fx):
    fx.run("run")
    fx.edit("captions", '"""Fixture captions', '# a new comment\n"""Fixture captions, reworded')
    fx.edit("helper", "def top(rows, k):\n", "def top(rows, k):\n    \"\"\"New docstring.\"\"\"\n")
    states = {s["name"]: s["state"] for s in json.loads(fx.run("status", "--json").stdout)["stages"]}
    assert states == dict.fromkeys(["ingest", "project", "captions", "score"], "fresh")

    fx.edit("helper", "[-k:]", "[-k:][::-1]")  # logic change in a helper imported in a function
    by = {s["name"]: s for s in json.loads(fx.run("status", "--json").stdout)["stages"]}
    assert by["captions"]["state"] == "stale"
    assert by["captions"]["causes"] == [{"kind": "code", "detail": "pipefx.helper: code changed"}]
    assert by["project"]["state"] == "fresh" and by["score"]["state"] == "stale"
    assert fx.actions() == {"ingest": "cached", "project": "cached", "captions": "ran",
                            "score": "ran"}

    fx.edit("textutil", '", ".join', '"; ".join')  # a relatively imported helper
    by = {s["name"]: s for s in json.loads(fx.run("status", "--json").stdout)["stages"]}
    assert by["captions"]["causes"] == [{"kind": "code", "detail": "pipefx.textutil: code changed"}]

    fx.edit("captions", "cfg.top_k)", "cfg.top_k + 0)")  # logic change in the stage module
    by = {s["name"]: s for s in json.loads(fx.run("status", "--json").stdout)["stages"]}
    details = [c["detail"] for c in by["captions"]["causes"]]
    assert "pipefx.captions: code changed" in details


def test_failing_stage_names_itself_and_keeps_earlier_artifacts(fx):
    proc = fx.run("run", "--json", "-s", "score.fail=true", check=False)
    assert proc.returncode == 1
    assert "stage 'score' failed: RuntimeError: the fixture was told to fail" in proc.stderr
    assert "Traceback" not in proc.stderr
    done = {s["name"]: s["action"] for s in json.loads(proc.stdout)["stages"]}
    assert done == {"ingest": "ran", "project": "ran", "captions": "ran"}
    logs = list((fx.store / "logs").glob("*-score-*.log"))
    assert logs and "Traceback" in logs[0].read_text()
    assert fx.run("verify").returncode == 0
    assert fx.actions() == {"ingest": "cached", "project": "cached", "captions": "cached",
                            "score": "ran"}
    debug = fx.run("run", "--debug", "-s", "score.fail=true", check=False)
    assert debug.returncode == 1 and "Traceback" in debug.stderr


# Parks a partition of the fixture stage until its process is killed, so the test kills the run
# at a known point (inside run_partition: staging dir, owner.json and lock fully written) rather
# than whenever it polls. Killing at a random point could land between the staging dir's mkdir
# and its owner.json, which the store deliberately keeps for 10 s (it may be a live writer), so
# `gc --older-than 0s` right after would leave it.
_HOLD = '''def _hold(name):
    import os, pathlib
    hold = os.environ.get("PIPEFX_HOLD")
    if hold and (pathlib.Path(hold) / name).exists():
        (pathlib.Path(hold) / f"{name}.held").touch()
        while True:
            time.sleep(0.05)


def run_partition(cfg, inputs, name, out, scratch):
    _hold(name)
'''


def test_sigkill_mid_partitioned_stage_resumes_unfinished_partitions(fx, tmp_path):
    fx.edit("project", "def run_partition(cfg, inputs, name, out, scratch):\n", _HOLD)
    hold = tmp_path / "hold"
    hold.mkdir()
    for name in ("3", "4", "5"):  # partitions 1 and 2 commit; the run parks in the next one
        (hold / name).touch()
    args = ("-s", "ingest.sequences=[1,2,3,4,5]")
    proc = fx.popen("run", *args, PIPEFX_HOLD=str(hold))
    parts = fx.store / "partitions" / "project"
    staging = fx.store / "staging" / "project"

    def store_state() -> str:
        staged = sorted(str(p.relative_to(fx.store)) for p in fx.store.glob("staging/*/*"))
        return (f"held={sorted(p.name for p in hold.glob('*.held'))} "
                f"manifests={len(list(parts.glob('*/manifest.json')))} staging={staged}")

    # Wait on the run's own progress: two partitions committed and one parked. The deadline only
    # guards against a hang (each CLI call in these tests already gets 60 s).
    deadline = time.monotonic() + 180
    while not (list(hold.glob("*.held")) and len(list(parts.glob("*/manifest.json"))) >= 2):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            out, err = proc.communicate()
            raise AssertionError(f"run did not park in a partition (rc {proc.returncode}; "
                                 f"{store_state()})\nstdout: {out}\nstderr: {err}")
        time.sleep(0.02)
    state = store_state()
    proc.send_signal(signal.SIGKILL)
    out, err = proc.communicate()
    why = f"at kill: {state}\nstdout: {out}\nstderr: {err}"
    assert proc.returncode == -signal.SIGKILL, why

    done = len(list(parts.glob("*/manifest.json")))
    assert done == 2, why
    assert not (fx.store / "objects" / "project").exists() or \
        not list((fx.store / "objects" / "project").iterdir()), why
    # The killed writer left its staging dir behind (so the gc check below is not vacuous).
    owners = [json.loads((d / "owner.json").read_text())["pid"] for d in staging.glob("*")
              if (d / "owner.json").is_file()]
    assert proc.pid in owners, (owners, why)

    status = {s["name"]: s["state"] for s in
              json.loads(fx.run("status", "--json", *args).stdout)["stages"]}
    assert status["project"] == "missing"
    assert fx.run("verify").returncode == 0
    rerun = {s["name"]: s for s in fx.run_json("run", *args)["stages"]}
    assert rerun["project"]["action"] == "ran"
    assert rerun["project"]["partitions"] == {"ran": 5 - done, "cached": done, "restored": 0}
    assert fx.run("verify").returncode == 0
    # The killed writer's staging dir is gone (removed by the rerun or gc).
    fx.run("gc", "--older-than", "0s")
    left = [str(p.relative_to(fx.store)) for p in (fx.store / "staging").glob("*/*")]
    assert not left, (left, why)


def test_two_concurrent_runs_compute_each_stage_once(fx):
    args = ("run", "--json", "-s", "project.delay_s=0.3")
    a, b = fx.popen(*args), fx.popen(*args)
    outs = [p.communicate(timeout=60) for p in (a, b)]
    assert a.returncode == 0 and b.returncode == 0, outs
    runs = [json.loads(o)["stages"] for o, _ in outs]
    for i, name in enumerate(["ingest", "project", "captions", "score"]):
        actions = sorted(r[i]["action"] for r in runs)
        assert actions == ["cached", "ran"], (name, actions)
        assert runs[0][i]["key"] == runs[1][i]["key"]
    ran = sum(r[1]["partitions"]["ran"] for r in runs)
    assert ran == 3


def test_selection_until_only_from(fx):
    assert fx.actions("--until", "captions") == {"ingest": "ran", "captions": "ran"}
    missing = fx.run("run", "--only", "score", check=False)
    assert missing.returncode == 1 and "stage 'project' is needed" in missing.stderr
    assert fx.actions("--only", "project") == {"ingest": "cached", "project": "ran"}
    assert fx.actions("--from", "captions") == {"ingest": "cached", "project": "cached",
                                                "captions": "cached", "score": "ran"}
    forced = fx.actions("--only", "captions", "--force")
    assert forced == {"ingest": "cached", "captions": "ran"}
    bad = fx.run("run", "--until", "scor", check=False)
    assert bad.returncode == 1 and "did you mean 'score'?" in bad.stderr


def test_content_file_enters_the_key_by_content(fx, tmp_path):
    pred = tmp_path / "pred.jsonl"
    pred.write_text("a\n")
    fx.run("run", "-s", f"score.predictions={pred}")
    moved = tmp_path / "moved.jsonl"
    moved.write_text("a\n")
    assert fx.actions("-s", f"score.predictions={moved}")["score"] == "cached"
    moved.write_text("b\n")
    by = {s["name"]: s for s in
          json.loads(fx.run("status", "--json", "-s", f"score.predictions={moved}").stdout)["stages"]}
    assert by["score"]["state"] == "stale"
    assert by["score"]["causes"][0]["kind"] == "config"
    assert by["score"]["causes"][0]["detail"].startswith("score.predictions: blake2b:")
    gone = fx.run("status", "-s", f"score.predictions={tmp_path}/nope.jsonl", check=False)
    assert gone.returncode == 1 and "score.predictions" in gone.stderr and "nope.jsonl" in gone.stderr


def test_show_prints_manifest_with_path(fx):
    fx.run("run")
    m = json.loads(fx.run("show", "project", "--json").stdout)
    assert m["stage"] == "project" and m["outputs"] == {"total": 189.0}
    assert m["path"].endswith(m["key"]) and sorted(m["partitions"]) == ["1", "2", "3"]
    assert "stats.json" in m["files"] and m["schema_version"] == 1
    assert "project" in fx.run("show", "project").stdout


def test_the_runner_says_once_why_auto_precision_runs_fp32(monkeypatch, tmp_path):
    """A CPU without bf16 units runs `precision: auto` stages in fp32 at about twice the README's
    times: the first such stage to compute says so, once a run; a bf16 CPU or a GPU hears
    nothing, and neither does a stage with a fixed precision."""
    from types import SimpleNamespace

    from pipeline import runner
    from stages.training import precision

    def told(has_bf16: bool, gpu: bool, sections) -> list[str]:
        monkeypatch.setattr(precision, "cpu_has_bf16", lambda: has_bf16)
        driver = tmp_path / "version"
        driver.unlink(missing_ok=True)
        if gpu:
            driver.write_text("NVRM")
        monkeypatch.setattr(runner, "GPU_DRIVER", driver)
        lines: list[str] = []
        r = runner.Runner(store=None, cfg=None, table=None, plans={}, echo=lines.append)
        for s in sections:
            r._tell_precision(SimpleNamespace(precision=s))
        return lines

    lines = told(False, False, ["float32", "auto", "auto", None])
    assert len(lines) == 1 and "no bf16 units" in lines[0] and "fp32" in lines[0]
    assert told(False, False, ["float32", "bfloat16", None]) == []
    assert told(True, False, ["auto", "auto"]) == []
    assert told(False, True, ["auto"]) == []
