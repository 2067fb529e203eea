"""`pipeline table` on a two-stage fixture table (captions -> score): variants share upstream
artifacts, missing variants are named with their command, the table bolds the best value."""
from __future__ import annotations

import json

import pytest

from pipeline.errors import PipelineError
from pipeline.table import (PAPER_VARIANTS, TableRequest, Variant, collect, parse_variant,
                            render_markdown, split_overrides, write)

FIXTURE = {
    "__init__.py": '''
        from pathlib import Path
        from pydantic import Field
        from pipeline.registry import StageSpec, StageTable
        from schemas.base import Outputs, Section

        class CaptionsConfig(Section):
            format: str = "json"

        class ScoreConfig(Section):
            quality: float = 0.5
            fail: bool = False

        class Config(Section):
            profile: str = "tablefx"
            captions: CaptionsConfig = Field(default_factory=CaptionsConfig)
            score: ScoreConfig = Field(default_factory=ScoreConfig)

        class CaptionsOutputs(Outputs):
            format: str

        class ScoreOutputs(Outputs):
            f1: float

        TABLE = StageTable(
            stages=(StageSpec("captions", "tablefx.captions", lambda cfg: ()),
                    StageSpec("score", "tablefx.score", lambda cfg: ("captions",))),
            config_model=Config,
            outputs_model=lambda stage: globals()[stage.capitalize() + "Outputs"],
            profile=str(Path(__file__).with_name("profile.yaml")))
    ''',
    "profile.yaml": "profile: tablefx\n",
    "captions.py": '''
        def run(cfg, inputs, out, scratch):
            (out / "captions.jsonl").write_text("")
            return {"format": cfg.format}
    ''',
    "score.py": '''
        import json

        def _m(f1, halluc):
            return {"f1": f1, "precision": f1, "recall": f1, "range_mae": 10 * (1 - f1),
                    "bearing_acc": None, "azimuth_mae": 5.0, "hallucination": halluc,
                    "parse_failure_rate": 0.0, "n_frames": 8}

        def run(cfg, inputs, out, scratch):
            if cfg.fail:
                raise RuntimeError("told to fail")
            fmt = inputs["captions"].outputs["format"]
            q = cfg.quality
            scores = {"overall": _m(q, 1 - q), "format": fmt,
                      "per_weather": {"normal": _m(q, 0.1), "fog": _m(q / 2, 0.6)},
                      "baselines": {"prior": _m(0.2, 0.8)},
                      "baselines_per_weather": {"prior": {"normal": _m(0.3, 0.7),
                                                          "fog": _m(0.1, 0.9)}},
                      "prior_definition": {"caption": f"prior-{fmt}", "pattern": ["sedan"],
                                           "train_empty_rate": 0.4}}
            (out / "scores.json").write_text(json.dumps(scores))
            return {"f1": q}
    ''',
}


@pytest.fixture
def req(variant_request):
    lines: list[str] = []
    r = variant_request("tablefx", FIXTURE)
    r.echo = lines.append
    r.lines = lines  # type: ignore[attr-defined]
    return r


VARIANTS = [Variant("good", ("score.quality=0.8",)), Variant("plain", ()),
            Variant("prose", ("captions.format=prose", "score.quality=0.6"))]


def test_split_and_parse_variants():
    assert split_overrides("align.pool=xattn,teacher.grid=[8,4]") == \
        ["align.pool=xattn", "teacher.grid=[8,4]"]
    assert split_overrides("a.b='x,y', c={d: 1, e: 2},") == ["a.b='x,y'", "c={d: 1, e: 2}"]
    v = parse_variant("xattn:align.pool=xattn,teacher.grid=[8,4]")
    assert v == Variant("xattn", ("align.pool=xattn", "teacher.grid=[8,4]"))
    assert parse_variant("base:") == Variant("base", ())
    for bad in ("no-colon", ":a.b=1", "x y:a=1", "v:a.b"):
        with pytest.raises(PipelineError, match="--variant"):
            parse_variant(bad)
    assert [v.name for v in PAPER_VARIANTS] == ["camera", "5ch-prose", "66ch-prose",
                                                "5ch-json", "5ch-json-xattn", "5ch-json-nonorm",
                                                "5ch-json-noalign", "5ch-json-detections"]
    assert "teacher.grid=[8,4]" in PAPER_VARIANTS[4].overrides


def test_paper_variants_validate_against_the_real_config(tmp_path):
    from artifacts.store import Store
    from pipeline.config import load_config
    from pipeline.registry import DEFAULT_TABLE as table

    for v in PAPER_VARIANTS:
        cfg = load_config(None, list(v.overrides), model=table.config_model).config
        assert cfg.captions.format in ("json", "prose")
    # Spelling out the demo defaults changes no key: 5ch-json-detections is the plain demo run,
    # and 5ch-json (the paper's Stage 2) shares everything with it up to the head.
    from artifacts.codehash import CodeHasher
    from pipeline.plan import plan

    hasher = CodeHasher(tmp_path / "code.json")
    keys = [{n: p.key for n, p in plan(load_config(None, sets, model=table.config_model).config,
                                        table, hasher).items()}
            for sets in ([], list(PAPER_VARIANTS[7].overrides), list(PAPER_VARIANTS[3].overrides))]
    assert keys[0] == keys[1]
    stage2 = ("finetune", "decode", "score")
    assert ({n: k for n, k in keys[0].items() if n not in stage2}
            == {n: k for n, k in keys[2].items() if n not in stage2})
    assert all(keys[0][n] != keys[2][n] for n in stage2)
    xattn = load_config(None, list(PAPER_VARIANTS[4].overrides), model=table.config_model)
    assert (xattn.config.align.pool, tuple(xattn.config.teacher.grid)) == ("xattn", (8, 4))
    assert TableRequest(sets=["a.b=1"], store=Store("/tmp/s")).run_command(
        PAPER_VARIANTS[4]).endswith("-s align.pool=xattn -s 'teacher.grid=[8,4]' -s "
                                    "align.output_norm=layernorm -s detect.enabled=false "
                                    "--store /tmp/s")
    nonorm, noalign = (load_config(None, list(v.overrides), model=table.config_model).config
                       for v in PAPER_VARIANTS[5:7])
    assert nonorm.align.output_norm == "none" and noalign.finetune.encoder == "radar_scratch"
    # a head is trained only where a column shows it or Stage 2 reads it
    from pipeline.claims import HEAD_COLUMNS

    shown = {source for _, source, _ in HEAD_COLUMNS} | {"5ch-json-detections"}
    assert {v.name for v in PAPER_VARIANTS
            if load_config(None, list(v.overrides), model=table.config_model).config
            .detect.enabled} == shown


def test_missing_then_run_shares_upstream(req, tmp_path):
    before = collect(req, VARIANTS)
    assert [r.state for r in before] == ["missing"] * 3 and not req.lines
    md = render_markdown(before, req)
    assert "No configuration has a score artifact" in md
    assert "pipeline run --until score -s score.quality=0.8 --store" in md

    results = collect(req, VARIANTS, run=True)
    assert [r.state for r in results] == ["present"] * 3
    assert [r.key for r in results] == [r.key for r in before]
    captions = [line.split()[1] for line in req.lines if line.split()[0] == "captions"]
    assert captions == ["ran", "cached", "ran"]  # json shared by good/plain; prose is new
    assert [line.split()[1] for line in req.lines if line.split()[0] == "score"] == ["ran"] * 3

    req.lines.clear()
    again = collect(req, VARIANTS, run=True)  # everything cached: nothing runs
    assert [r.scores for r in again] == [r.scores for r in results] and not req.lines


def test_table_markdown_json_and_chart(req, tmp_path):
    results = collect(req, [*VARIANTS, Variant("broken", ("score.fail=true",))], run=True)
    assert results[-1].state == "failed" and "told to fail" in results[-1].error
    out = tmp_path / "out"
    written = write(results, req, out)
    assert [p.name for p in written] == ["table1.md", "table1.json", "table1_weather.png",
                                         "claims.md", "claims.json"]
    claims = json.loads((out / "claims.json").read_text())
    assert [c["id"] for c in claims["claims"]] == [f"C{i}" for i in range(1, 9)]
    # the fixture's variants have none of the paper's names: every claim says what it lacks
    assert {c["verdict"] for c in claims["claims"]} == {"inconclusive"}
    assert "not computed" in (out / "claims.md").read_text()
    md = (out / "table1.md").read_text()
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in md.splitlines() if line.startswith("| ")}
    assert rows[""] == ["**good**", "**plain**", "**prose**", "*prior (json)*",
                        "*prior (prose)*"]
    assert rows["*format*"] == ["json", "json", "prose", "json", "prose"]
    assert rows["Class F1"] == ["**0.800**", "0.500", "0.600", "0.200", "0.200"]
    assert rows["Range MAE (m)"] == ["**2.0**", "5.0", "4.0", "8.0", "8.0"]
    assert rows["Hallucination"] == ["**0.200**", "0.500", "0.400", "0.800", "0.800"]
    assert rows["Azimuth MAE (°)"] == ["**5.0**", "**5.0**", "**5.0**", "5.0", "5.0"]  # ties
    assert rows["Bearing acc."] == ["—"] * 5
    assert rows["fog"] == ["0.400 / 0.600", "0.250 / 0.600", "0.300 / 0.600", "0.100 / 0.900",
                           "0.100 / 0.900"]
    assert "`prior-prose`" in md and "**broken** (failed: stage 'score' failed" in md
    table = json.loads((out / "table1.json").read_text())
    assert [v["state"] for v in table["variants"]] == ["present"] * 3 + ["failed"]
    assert [p["label"] for p in table["priors"]] == ["prior (json)", "prior (prose)"]
    from PIL import Image
    with Image.open(out / "table1_weather.png") as im:
        assert im.width > 500 and im.height > 400


def test_cli_table(req, tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli import app

    store, out = str(req.store.root), str(tmp_path / "cli")
    cli = CliRunner()
    missing = cli.invoke(app, ["table", "--store", store, "--out", out, "--variant",
                               "a:score.quality=0.9", "--variant", "b:"])
    assert missing.exit_code == 1
    assert "variant a missing; compute it with: pipeline run --until score -s " \
           "score.quality=0.9" in missing.stderr
    assert "pipeline table --run" in missing.stderr
    ran = cli.invoke(app, ["table", "--run", "--json", "--store", store, "--out", out,
                           "--variant", "a:score.quality=0.9", "--variant", "b:"])
    assert ran.exit_code == 0, ran.stderr
    summary = json.loads(ran.stdout)
    assert [v["state"] for v in summary["variants"]] == ["present", "present"]
    md = (tmp_path / "cli" / "table1.md").read_text()
    assert "| Class F1 | **0.900** | 0.500 | 0.200 |" in md
    bad = cli.invoke(app, ["table", "--store", store, "--out", out, "--variant",
                           "a:score.qualty=1"])
    assert bad.exit_code == 1 and "variant 'a'" in bad.stderr and "score.qualty" in bad.stderr
    dup = cli.invoke(app, ["table", "--store", store, "--variant", "a:", "--variant", "a:"])
    assert dup.exit_code == 1 and "distinct" in dup.stderr
