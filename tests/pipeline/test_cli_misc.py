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
