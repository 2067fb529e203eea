"""CLI behaviours without fixture stages: help, durations, dag, simulate's contract."""
from __future__ import annotations

import pytest
from typer.testing import CliRunner

from pipeline.cli import app, parse_duration
from pipeline.errors import PipelineError

runner = CliRunner()


@pytest.mark.parametrize("cmd", ["run", "status", "show", "verify", "gc", "push", "pull", "dag",
                                 "simulate"])
def test_every_command_has_help(cmd):
    res = runner.invoke(app, [cmd, "--help"])
    assert res.exit_code == 0 and "Usage" in res.output


def test_run_help_lists_the_contract_options():
    out = runner.invoke(app, ["run", "--help"], terminal_width=200).output
    for opt in ("--until", "--only", "--from", "--config", "--set", "--store", "--force", "--json"):
        assert opt in out


def test_parse_duration():
    assert parse_duration("7d") == 7 * 86400 and parse_duration("90") == 90
    assert parse_duration("1.5h") == 5400
    with pytest.raises(PipelineError, match="cannot parse duration"):
        parse_duration("soon")


def test_simulate_calls_the_simulator_contract(monkeypatch, tmp_path):
    import sys
    import types

    seen = {}
    fake = types.ModuleType("stages.kradar.simulator")
    fake.simulate_tree = lambda **kw: seen.update(kw) or {"n_frames": 2}
    monkeypatch.setitem(sys.modules, "stages.kradar.simulator", fake)
    res = runner.invoke(app, ["simulate", str(tmp_path), "--geometry", "test", "--frames", "2",
                              "--sequences", "38,42", "--seed", "5"])
    assert res.exit_code == 0, res.output
    assert seen == {"out_dir": tmp_path, "geometry": "test", "sequences": [38, 42],
                    "frames_per_sequence": 2, "seed": 5}
    bad = runner.invoke(app, ["simulate", str(tmp_path), "--sequences", "a,b"])
    assert bad.exit_code == 1


def test_installed_cli_finds_stage_code_outside_the_checkout(tmp_path):
    """An installed `pipeline` (editable installs resolve packages through a meta-path finder,
    not sys.path) must still hash the stage modules when run from any directory."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PIPELINE_STAGES")}
    probe = subprocess.run([sys.executable, "-c", "import pipeline"], cwd=tmp_path, env=env,
                           capture_output=True)
    if probe.returncode != 0:
        pytest.skip("the project is not pip-installed in this interpreter")
    proc = subprocess.run([sys.executable, "-m", "pipeline", "status", "--json",
                           "--store", str(tmp_path / "store")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "not found on sys.path" not in proc.stderr
