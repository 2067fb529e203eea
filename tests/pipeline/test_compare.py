"""`pipeline compare` on a two-stage fixture table (captions -> score) whose score writes real
per-frame counts: arm − base by the paired bootstrap, on val unless told otherwise, seed by
seed, with a test comparison labelled report-only."""
from __future__ import annotations

import json

import pytest

from pipeline.compare import Seeds, compare, compare_arms, expand, render, split_of
from pipeline.errors import PipelineError
from pipeline.table import Variant

FIXTURE = {
    "__init__.py": '''
        from pathlib import Path
        from pydantic import Field
        from pipeline.registry import StageSpec, StageTable
        from schemas.base import Outputs, Section

        class CaptionsConfig(Section):
            seed: int = 0

        class ScoreConfig(Section):
            found: int = 2          # objects of 4 found per frame (one fewer in fog)
            split: str = "test"
            head: bool = False

        class Config(Section):
            profile: str = "comparefx"
            captions: CaptionsConfig = Field(default_factory=CaptionsConfig)
            score: ScoreConfig = Field(default_factory=ScoreConfig)

        class CaptionsOutputs(Outputs):
            seed: int

        class ScoreOutputs(Outputs):
            n: int

        TABLE = StageTable(
            stages=(StageSpec("captions", "comparefx.captions", lambda cfg: ()),
                    StageSpec("score", "comparefx.score", lambda cfg: ("captions",))),
            config_model=Config,
            outputs_model=lambda stage: globals()[stage.capitalize() + "Outputs"],
            profile=str(Path(__file__).with_name("profile.yaml")))
    ''',
    "profile.yaml": "profile: comparefx\n",
    "captions.py": '''
        def run(cfg, inputs, out, scratch):
            (out / "captions.jsonl").write_text("")
            return {"seed": cfg.seed}
    ''',
    "score.py": '''
        import json
        import numpy as np
        from stages.captioning.metrics import STATS
        from stages.score import FRAME_STATS, HEAD_FRAME_STATS, write_frame_stats

        def run(cfg, inputs, out, scratch):
            seed = inputs["captions"].outputs["seed"]
            frames = [{"frame_id": f"{s}/{i}", "seq": s, "weather": "fog" if s > 3 else "normal"}
                      for s in range(1, 7) for i in range(20)]
            rng = np.random.default_rng(seed)
            c = {n: i for i, n in enumerate(STATS)}
            stats = np.zeros((len(frames), len(STATS)))
            for k, f in enumerate(frames):
                tp = max(0, min(4, cfg.found - (f["weather"] == "fog") + int(rng.integers(-1, 2))))
                stats[k, c["tp"]], stats[k, c["n_gt"]], stats[k, c["n_pred"]] = tp, 4, 4
                stats[k, c["frames"]] = 1
            write_frame_stats(out / FRAME_STATS, frames, stats)
            if cfg.head:
                write_frame_stats(out / HEAD_FRAME_STATS, frames, stats)
            scores = {"split": cfg.split, "overall": {"f1": float(stats[:, 0].sum()) / 480},
                      "ci": {"level": 0.95, "resampling": {"replicates": 500}}}
            (out / "scores.json").write_text(json.dumps(scores))
            return {"n": len(frames)}
    ''',
}


@pytest.fixture
def req(variant_request):
    return variant_request("comparefx", FIXTURE)


ARMS = [Variant("base", ()), Variant("more", ("score.found=3",)),
        Variant("same", ("score.found=2",))]


def test_val_is_the_default_split_and_an_arm_may_not_choose_its_own():
    assert split_of([], ARMS) == (["score.split=val"], None)
    assert split_of(["score.split=test"], ARMS) == (["score.split=test"], "test")
    with pytest.raises(PipelineError, match="same split"):
        split_of([], [Variant("a", ()), Variant("b", ("score.split=test",))])
    rounds = expand(ARMS[:2], Seeds.parse("captions.seed=0,1"))
    assert [[v.name for v in r] for r in rounds] == [["base@0", "more@0"], ["base@1", "more@1"]]
    assert rounds[1][1].overrides == ("score.found=3", "captions.seed=1")
    with pytest.raises(PipelineError, match="key.path=v1"):
        Seeds.parse("captions.seed")
    both = expand(ARMS[:1], Seeds.parse("captions.seed, score.seed=4,5"))
    assert both[1][0].overrides == ("captions.seed=5", "score.seed=5")
    with pytest.raises(PipelineError, match="named twice"):
        Seeds.parse("score.seed,score.seed=0,1")
    with pytest.raises(PipelineError, match="key.path=v1"):
        Seeds.parse(",score.seed=0,1")


def test_arm_minus_base_by_the_paired_bootstrap(req):
    req.sets = split_of([], ARMS)[0]
    missing, rounds = compare_arms(req, ARMS)
    assert missing is None and all(r.scores is None for r in rounds[0])
    result, _ = compare_arms(req, ARMS, run=True)
    assert result["split"] == "val" and result["replicates"] == 500
    more, same = result["rows"]
    f1 = more["differences"]["f1"]
    assert more["arm"] == "more" and more["n_frames"] == 120 and more["n_sequences"] == 6
    assert f1["diff"] == pytest.approx(0.25, abs=0.02) and f1["ci"][0] > 0   # one more of 4
    assert same["differences"]["f1"]["diff"] == 0.0                         # the same frames
    assert set(f1["per_weather"]) == {"fog", "normal"}
    text = render(result)
    assert "on **val**" in text and "REPORT ONLY" not in text
    assert "| more | base | 120 | 6 | +0.250" in text and "better" in text
    assert "## more − base, per weather" in text and "| fog | 3 | +0.250" in text
    assert more["sequences_per_weather"] == {"fog": 3, "normal": 3}
    with pytest.raises(PipelineError, match="head_frame_stats.npz"):
        compare(_rounds(req, ARMS), model="head", n_boot=100)


def _rounds(req, arms):
    from pipeline.table import collect

    return [collect(req, arms)]


def test_seed_by_seed_with_the_mean_and_a_test_comparison_is_labelled(req):
    req.sets = ["score.split=test", "score.head=true"]
    result, _ = compare_arms(req, ARMS[:2], seeds=Seeds.parse("captions.seed=0,1,2"),
                             run=True, model="head")
    assert [r["arm"] for r in result["rows"]] == ["more@0", "more@1", "more@2"]
    assert [r["base"] for r in result["rows"]] == ["base@0", "base@1", "base@2"]
    (mean,) = result["means"]
    diffs = [r["differences"]["f1"]["diff"] for r in result["rows"]]
    assert mean["arm"] == "more" and mean["diff"]["f1"] == pytest.approx(sum(diffs) / 3)
    assert (mean["better"]["f1"], mean["worse"]["f1"]) == (3, 0)   # one more of 4, every seed
    text = render(result)
    assert "TEST SPLIT — REPORT ONLY" in text and "mean of 3 seeds" in text
    assert "(better on 3 of 3)" in text


def test_cli_compare(req):
    from typer.testing import CliRunner

    from pipeline.cli import app

    store = str(req.store.root)
    cli = CliRunner()
    args = ["compare", "--store", store, "--variant", "base:", "--variant", "more:score.found=3"]
    missing = cli.invoke(app, args)
    assert missing.exit_code == 1
    assert "arm more missing; compute it with: pipeline run --until score -s " \
           "score.split=val -s score.found=3" in missing.stderr
    ran = cli.invoke(app, [*args, "--run", "--json"])
    assert ran.exit_code == 0, ran.stderr
    assert json.loads(ran.stdout)["rows"][0]["differences"]["f1"]["ci"][0] > 0
    one = cli.invoke(app, ["compare", "--store", store, "--variant", "base:"])
    assert one.exit_code == 1 and "two arms" in one.stderr
