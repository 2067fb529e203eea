"""The `score` stage end to end on a tiny hand-made ingest/captions/project/decode fixture."""
from __future__ import annotations

import json

import numpy as np
import pytest

from artifacts.view import Artifact
from schemas.captions import CaptionsConfig
from schemas.score import ScoreConfig
from stages import captions, score
from stages.common.jsonl import InputError

KEYS = {"f1", "precision", "recall", "range_mae", "bearing_acc", "azimuth_mae", "hallucination",
        "parse_failure_rate", "near_share", "near_range_mae", "near_azimuth_mae", "n_frames"}
SEQS = {1: ("train", "normal"), 5: ("val", "normal"), 38: ("test", "fog"),
        46: ("test", "heavy_snow")}


def _objects(seq, i):
    if seq == 1:  # the train split: mostly one sedan ahead at 10 m (the prior's caption)
        return [{"class": "Sedan", "range_m": 10.0, "azimuth_deg": 0.0}] if i < 3 else []
    return [{"class": "Sedan", "range_m": 8.0 + 3 * i, "azimuth_deg": 20.0 - 9 * i},
            {"class": "Pedestrian", "range_m": 30.0 - i, "azimuth_deg": -30.0}][: 1 + i % 2]


def _write_jsonl(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


@pytest.fixture(scope="module")
def fixture(tmp_path_factory):
    import zarr
    from PIL import Image

    root = tmp_path_factory.mktemp("score")
    frames = []
    for seq, (split, weather) in SEQS.items():
        for i in range(4):
            cam = root / "cam" / f"{seq}_{i}.png"
            cam.parent.mkdir(exist_ok=True)
            img = np.zeros((48, 128, 3), np.uint8)
            img[:, :64, 0] = 200  # left (front-left camera) half red, right half blue
            img[:, 64:, 2] = 200
            Image.fromarray(img).save(cam)
            frames.append({"frame_id": f"{seq}/{i:05d}", "seq": seq, "split": split,
                           "weather": weather, "files": {"camera": str(cam)},
                           "objects": _objects(seq, i)})
    (root / "ingest").mkdir()
    _write_jsonl(root / "ingest" / "frames.jsonl", frames)
    ingest = Artifact("ingest", "a" * 64, root / "ingest", {"outputs": {"n_frames": 16}})

    (root / "captions").mkdir()
    cap_out = captions.run(CaptionsConfig(format="json"), {"ingest": ingest},
                           root / "captions", root / "scratch")
    cap = Artifact("captions", "b" * 64, root / "captions", {"outputs": cap_out})

    parts = {}
    for seq in (5, 38, 46):
        g = zarr.open_group(str(root / "project" / "parts" / str(seq) / "radar.zarr"), mode="w")
        rng_m, az = np.linspace(0, 60, 24), np.linspace(-60, 60, 20)
        radar = np.random.default_rng(seq).normal(size=(4, 5, 24, 20)).astype(np.float32)
        radar[:, 0, 5, 8] += 10  # a bright return
        g.create_array("radar", data=radar)
        g.create_array("frame_id", data=np.arange(4, dtype=np.int32))
        g.create_array("range_m", data=rng_m)
        g.create_array("azimuth_deg", data=az)
        parts[str(seq)] = {}
    project = Artifact("project", "c" * 64, root / "project", {"partitions": parts,
                                                                "outputs": {}})

    caps = [json.loads(x) for x in (root / "captions" / "captions.jsonl").read_text().split("\n")
            if x]
    test = [c for c in caps if c["split"] == "test"]
    preds = [{"frame_id": c["frame_id"], "text": c["json"]} for c in test]
    preds[1]["text"] = "```json\n" + test[1]["json"][:-25] + "\n```"   # truncated, fenced
    preds[2]["text"] = "I cannot tell."                                 # a parse failure
    # decode writes val frames too (score.split picks): perfect captions there
    preds += [{"frame_id": c["frame_id"], "text": c["json"]} for c in caps if c["split"] == "val"]
    (root / "decode").mkdir()
    _write_jsonl(root / "decode" / "predictions.jsonl", preds)
    _write_jsonl(root / "decode" / "predictions_zeros.jsonl", preds)   # radar ignored
    _write_jsonl(root / "decode" / "predictions_noise.jsonl",
                 [{**p, "text": '{"count":0,"objects":[]}'} for p in preds])
    decode = Artifact("decode", "d" * 64, root / "decode", {"outputs": {
        "format": "json", "n_frames": len(preds), "token_norm_projector": 42.0,
        "token_norm_embedding": 0.7}})
    return root, {"ingest": ingest, "project": project, "captions": cap, "decode": decode}


def test_score_end_to_end(fixture, tmp_path):
    root, inputs = fixture
    outputs = score.run(ScoreConfig(bootstrap=200, qualitative_per_weather=1), inputs, tmp_path,
                        root / "scratch")
    assert {p.name for p in tmp_path.iterdir()} == {"scores.json", "report.md", "weather.png",
                                                    "qualitative.png", "frame_stats.npz"}
    saved = np.load(tmp_path / "frame_stats.npz")
    assert saved["stats"].shape == (8, len(saved["columns"])) and saved["seq"][0] == "38"
    s = json.loads((tmp_path / "scores.json").read_text())
    assert set(s["overall"]) == KEYS and set(s["baselines"]["prior"]) == KEYS
    assert s["overall"]["n_frames"] == 8
    assert s["overall"]["parse_failure_rate"] == pytest.approx(1 / 8)
    assert s["parse_status"] == {"ok": 6, "partial": 1, "failed": 1, "missing": 0, "no_input": 0}
    assert s["split"] == "test" and s["ignored_lines"] == {"other_split": 4, "unknown": 0}
    assert s["ci"]["resampling"]["unit"] == "sequence"
    assert set(s["baselines_ci"]["prior"]["per_weather"]) == {"fog", "heavy_snow"}
    assert s["ci"]["resampling"]["sequences_per_weather"] == {"fog": 1, "heavy_snow": 1}
    assert 0.5 < s["overall"]["f1"] < 1 and s["overall"]["hallucination"] == 0.0
    assert s["overall"]["range_mae"] == 0.0 and s["overall"]["azimuth_mae"] == 0.0
    assert set(s["per_weather"]) == {"fog", "heavy_snow"} and set(s["per_sequence"]) == {"38",
                                                                                         "46"}
    assert set(s["per_weather"]["fog"]) == KEYS
    # the prior predicts the modal non-empty train pattern, one sedan ahead at 10 m
    assert s["prior_definition"] == {
        "caption": '{"count":1,"objects":[{"class":"sedan","azimuth_deg":0,"range_m":10}]}',
        "pattern": ["sedan"], "count": 1, "train_frames": 4, "pattern_frames": 3,
        "train_empty_rate": 0.25}
    assert outputs["train_empty_rate"] == 0.25
    from schemas.score import ScoreOutputs
    assert ScoreOutputs.model_validate(outputs).prior_caption == s["prior_definition"]["caption"]
    assert s["baselines"]["prior"]["n_frames"] == 8
    prior = s["baselines"]["prior"]
    assert prior["precision"] == 1.0 and prior["recall"] == pytest.approx(8 / 12)
    assert prior["range_mae"] == pytest.approx((2 + 1 + 4 + 7) / 4)  # sedans at 8, 11, 14, 17 m
    lo, hi = s["ci"]["overall"]["f1"]
    assert lo <= s["overall"]["f1"] <= hi
    # range error, model - prior, paired: the model is exact, the prior 3.5 m off on average
    rng = s["vs_prior_mae"]["range_mae"]
    assert rng["diff"] == pytest.approx(-3.5) and rng["ci"][1] < 0
    assert s["vs_prior_mae"]["azimuth_mae"]["diff"] == pytest.approx(
        s["overall"]["azimuth_mae"] - prior["azimuth_mae"])
    assert s["swap_test"]["changed_fraction_zeros"] == 0.0
    assert s["swap_test"]["changed_fraction_noise"] == 1.0 and s["swap_test"]["f1_noise"] == 0.0
    assert s["swap_test"]["verdict_zeros"] == "ignores the radar"
    drop = s["swap_test"]["f1_drop_noise"]
    assert drop["diff"] == pytest.approx(s["overall"]["f1"]) and drop["ci"][0] > 0
    assert s["swap_test"]["verdict_noise"] == "depends on the radar"
    assert s["swap_test"]["verdict"] == "changed but not informative"  # not both substitutes
    assert s["token_norms"] == {"token_norm_projector": 42.0, "token_norm_embedding": 0.7}
    assert outputs["n_frames"] == 8 and outputs["swap_changed_fraction"]["zeros"] == 0.0

    report = (tmp_path / "report.md").read_text()
    assert "| Class F1 |" in report and "| Hallucination |" in report
    assert "CHANGED BUT NOT INFORMATIVE" in report and "Split: **test**" in report
    assert "resampling sequences, stratified by weather" in report
    assert "fewer than 3 sequences" in report
    assert "| heavy_snow |" in report and "ratio: **60.00**" in report
    # per sequence: the model's and the prior's errors side by side, with the weather
    assert s["sequence_weather"] == {"38": "fog", "46": "heavy_snow"}
    by_seq = s["baselines_per_sequence"]["prior"]
    assert set(by_seq) == {"38", "46"} and all(set(m) == KEYS for m in by_seq.values())
    row = next(line for line in report.splitlines() if line.startswith("| 38 | fog |"))
    assert row.endswith(f"| {by_seq['38']['range_mae']:.1f} | {by_seq['38']['azimuth_mae']:.2f} |")
    assert "(sedan: 3 of 4 train frames)" in report and "empty caption: 25.0%" in report
    assert "Range MAE model − prior = **-3.5 m**" in report and "below the prior's" in report

    from PIL import Image
    for name in ("weather.png", "qualitative.png"):
        with Image.open(tmp_path / name) as im:
            assert im.width > 300 and im.height > 200


def test_score_val_split_same_report(fixture, tmp_path):
    root, inputs = fixture
    outputs = score.run(ScoreConfig(split="val", bootstrap=50, qualitative_per_weather=1),
                        inputs, tmp_path, root / "scratch")
    s = json.loads((tmp_path / "scores.json").read_text())
    assert s["split"] == "val" and outputs["split"] == "val"
    assert s["overall"]["n_frames"] == 4 and set(s["per_sequence"]) == {"5"}
    assert s["overall"]["f1"] == 1.0  # the perfect val captions, not the test ones
    assert s["ignored_lines"] == {"other_split": 8, "unknown": 0}
    assert "Split: **val**" in (tmp_path / "report.md").read_text()


def test_score_refuses_a_split_decode_did_not_caption(fixture, tmp_path):
    """`decode.splits=[test]` (pipeline sweep) captions no val frame: scoring val must say so,
    not score every val frame as an empty prediction."""
    from dataclasses import replace

    root, inputs = fixture
    dec = inputs["decode"]
    test_only = replace(dec, manifest={**dec.manifest,
                                       "outputs": {**dec.outputs, "splits": ["test"]}})
    with pytest.raises(InputError, match=r"decode.splits.*score.split='val'"):
        score.run(ScoreConfig(split="val", bootstrap=0), {**inputs, "decode": test_only},
                  tmp_path, root / "scratch")


def test_score_user_predictions_file_scores_the_split(fixture, tmp_path):
    """A file with half the test frames scores every test frame; the rest count as missing."""
    root, inputs = fixture
    caps = [json.loads(x) for x in (root / "captions" / "captions.jsonl").read_text().split("\n")
            if x]
    test = [c for c in caps if c["split"] == "test"]
    user = tmp_path / "mine.jsonl"
    _write_jsonl(user, [{"frame_id": c["frame_id"], "text": c["prose"]} for c in test[::2]]
                 + [{"frame_id": caps[0]["frame_id"], "text": "x"},   # a train frame
                    {"frame_id": "77/00001", "text": "x"}])           # in no split
    out = tmp_path / "out"
    out.mkdir()
    no_decode = {k: v for k, v in inputs.items() if k != "decode"}
    outputs = score.run(ScoreConfig(predictions=str(user), format="prose", bootstrap=0,
                                    qualitative_per_weather=1), no_decode, out, root / "scratch")
    s = json.loads((out / "scores.json").read_text())
    assert s["overall"]["n_frames"] == 8
    assert s["parse_status"] == {"ok": 4, "partial": 0, "failed": 0, "missing": 4, "no_input": 0}
    assert s["overall"]["parse_failure_rate"] == 0.0  # missing is empty, not a parse failure
    assert s["overall"]["precision"] == 1.0 and 0 < s["overall"]["recall"] < 1
    assert s["ignored_lines"] == {"other_split": 1, "unknown": 1}
    assert outputs["parse_status"]["missing"] == 4
    assert s["format"] == "prose" and "swap_test" not in s and "ci" not in s
    report = (out / "report.md").read_text()
    assert "Not run" in report and "missing 4" in report and "1 unknown" in report


def test_score_rejects_repeated_and_unmatched_frames(fixture, tmp_path):
    root, inputs = fixture
    bad = tmp_path / "bad.jsonl"
    cfg = ScoreConfig(predictions=str(bad), bootstrap=0)
    _write_jsonl(bad, [{"frame_id": "38/00001", "text": ""}, {"frame_id": "5/00000", "text": ""},
                       {"frame_id": "38/00001", "text": ""}])
    with pytest.raises(InputError, match=r"bad\.jsonl:3: frame_id '38/00001' appears twice "
                                         r"\(first on line 1\)"):
        score.run(cfg, inputs, tmp_path, root / "scratch")
    _write_jsonl(bad, [{"frame_id": "5/00000", "text": ""}, {"frame_id": "99/1", "text": ""}])
    with pytest.raises(InputError, match=r"bad\.jsonl: no prediction for any of the 8 frames of "
                                         r"the 'test' split \(1 line\(s\) for frames of other "
                                         r"splits, 1 for frame ids"):
        score.run(cfg, inputs, tmp_path, root / "scratch")


def test_swap_verdicts():
    assert score.swap_verdict(0.01, [0.1, 0.2]) == score.IGNORES
    assert score.swap_verdict(0.9, [0.01, 0.2]) == score.DEPENDS
    assert score.swap_verdict(0.9, [-0.02, 0.05]) == score.NOT_INFORMATIVE   # the case
    assert score.swap_verdict(0.9, [-0.2, -0.05]) == score.NOT_INFORMATIVE   # F1 rises
    assert score.swap_verdict(0.9, None) == score.NO_CI
    assert score.combined_swap_verdict([score.DEPENDS, score.DEPENDS]) == score.DEPENDS
    assert score.combined_swap_verdict([score.DEPENDS, score.NOT_INFORMATIVE]) == \
        score.NOT_INFORMATIVE
    assert score.combined_swap_verdict([score.IGNORES, score.IGNORES]) == score.IGNORES


def test_power_channels():
    from stages.captioning.heatmap import power_channels
    assert power_channels(["power", "v_mean", "v_peak", "range_m", "azimuth_deg"]) == [0]
    assert power_channels([f"d{i}" for i in range(64)] + ["range_m", "azimuth_deg"]) == \
        list(range(64))
    assert power_channels([str(i) for i in range(66)]) == list(range(64))


def _cap(split, objs, n=None):
    return {"split": split, "n_objects": len(objs) if n is None else n,
            "objects": [{"class": c, "range_m": r, "azimuth_deg": a} for c, r, a in objs]}


def test_prior_is_the_modal_non_empty_pattern_with_slot_medians():
    caps = [_cap("train", [("sedan", 10, 5), ("pedestrian", 20, -10)]),
            _cap("train", [("sedan", 14, -3), ("pedestrian", 30, 20)]),
            _cap("train", [("sedan", 12, 1), ("pedestrian", 26, 0)], n=5),
            _cap("train", [("pedestrian", 8, 0), ("sedan", 9, 0)]),   # other order: other pattern
            _cap("train", [("bus", 5, 0)]),
            *[_cap("train", []) for _ in range(4)],                  # the modal caption is empty
            *[_cap("val", [("bus", 1, 1)]) for _ in range(5)]]       # not train: ignored
    p = score.prior_caption(caps, "json")
    assert p.pattern == ("sedan", "pedestrian") and p.count == 2   # median count of 2, 2, 5
    assert p.caption == ('{"count":2,"objects":[{"class":"sedan","azimuth_deg":1,"range_m":12},'
                         '{"class":"pedestrian","azimuth_deg":0,"range_m":26}]}')
    assert (p.train_frames, p.pattern_frames) == (9, 3)
    assert p.train_empty_rate == pytest.approx(4 / 9)
    assert score.prior_caption(caps, "json", json_count=False).caption.startswith('{"objects"')
    assert score.prior_caption(caps, "prose").caption == (
        "There are 2 objects. Closest: a sedan ahead at 12 m, a pedestrian ahead at 26 m.")


def test_prior_ties_even_medians_and_all_empty():
    caps = [_cap("train", [("truck", 40, -30)]), _cap("train", [("truck", 41, -30)]),
            _cap("train", [("bus", 10, 3)]), _cap("train", [("bus", 13, 4)])]
    p = score.prior_caption(caps, "prose")  # tie: the lexicographically first pattern
    assert p.pattern == ("bus",)            # medians 11.5 m, 3.5 deg round half up
    assert p.caption == "There is 1 object: a bus ahead at 12 m."
    assert '"azimuth_deg":4,"range_m":12' in score.prior_caption(caps, "json").caption
    empty = score.prior_caption([_cap("train", []), _cap("test", [("bus", 1, 1)])], "json")
    assert (empty.caption, empty.pattern, empty.count) == ('{"count":0,"objects":[]}', (), 0)
    assert empty.train_empty_rate == 1.0
    with pytest.raises(InputError, match="no train-split frames"):
        score.prior_caption([_cap("test", [])], "json")


def test_report_judges_the_model_against_the_prior_by_the_paired_ci():
    from stages.captioning.report import _versus_prior

    def paired(lo, hi):
        return {"ci": [lo, hi], "p_better": 0.5}

    assert "above the prior" in _versus_prior(0.7, 0.5, paired(0.1, 0.3), "95%")[0]
    assert "NOT DISTINGUISHABLE" in _versus_prior(0.6, 0.6, paired(-0.03, 0.03), "95%")[0]
    assert "BELOW THE PRIOR" in _versus_prior(0.3, 0.5, paired(-0.3, -0.1), "95%")[0]
    assert "+0.200" in _versus_prior(0.7, 0.5, None, "95%")[0]
    assert _versus_prior(None, 0.5, None, "95%") == []


def test_report_judges_the_errors_against_the_prior_by_the_paired_ci():
    from stages.captioning.report import _errors_versus_prior

    def paired(diff, lo, hi):
        return {"diff": diff, "ci": [lo, hi]}

    lines = _errors_versus_prior({"range_mae": paired(-4.0, -6.0, -2.0),
                                  "azimuth_mae": paired(1.0, -0.5, 2.5)}, "95%")
    assert "below the prior's" in lines[0] and "not distinguishable" in lines[1]
    assert "above the prior's" in _errors_versus_prior(
        {"range_mae": paired(3.0, 1.0, 5.0)}, "95%")[0]
    assert _errors_versus_prior({"azimuth_mae": {"diff": None, "ci": [None, None]}}, "95%") == []
    assert _errors_versus_prior(None, "95%") == []


def test_a_percentile_s_monte_carlo_interval_covers_other_draws_and_shrinks():
    """`percentile_mc_interval` from one draw of B replicates should hold the same percentile
    of ~95 % of independent draws (what another `score.seed` or replicate count would give),
    and narrow as 1/sqrt(B)."""
    from stages.captioning import bootstrap

    rng = np.random.default_rng(1)
    width = {}
    for n in (1000, 4000):
        lo, hi = bootstrap.percentile_mc_interval(rng.normal(size=n), 2.5)
        others = np.array([np.percentile(rng.normal(size=n), 2.5) for _ in range(400)])
        covered = ((lo <= others) & (others <= hi)).mean()
        assert 0.85 <= covered <= 1.0, (n, covered)
        assert lo < -1.96 < hi            # the true 2.5th percentile, too
        width[n] = hi - lo
    assert 1.5 < width[1000] / width[4000] < 2.7, width
    small = bootstrap.percentile_mc_interval(np.arange(10.0), 50)
    assert small[0] <= 4.5 <= small[1] and 0 <= small[0] and small[1] <= 9


def test_a_paired_ci_at_the_edge_says_so():
    """`edge` is True exactly when a bound's Monte-Carlo interval holds 0, and the report then
    says the CI's verdict is the draw's call (decision 0248)."""
    from stages.captioning import bootstrap, metrics
    from stages.captioning.report import _errors_versus_prior, _versus_prior

    rng = np.random.default_rng(0)
    seq = np.repeat(np.arange(12), 20)
    weather = np.where(seq < 6, "fog", "normal")
    c = {name: i for i, name in enumerate(metrics.STATS)}
    n_gt = rng.integers(1, 4, size=seq.size)
    seen = []
    for shift in np.linspace(0.0, 0.6, 13):
        tp_a = np.minimum(n_gt, rng.integers(0, 3, size=seq.size))
        tp_b = np.minimum(n_gt, tp_a + (rng.random(seq.size) < shift * (seq % 3 == 0)))
        ab = []
        for tp in (tp_a, tp_b):
            st = np.zeros((seq.size, len(metrics.STATS)))
            st[:, c["tp"]], st[:, c["n_pred"]], st[:, c["n_gt"]] = tp, np.maximum(tp, 1), n_gt
            st[:, c["frames"]] = 1
            ab.append(st)
        d = bootstrap.paired_difference(ab[1], ab[0], weather, seq, n_boot=400, seed=0)
        for block in (d, *d["per_weather"].values()):
            (a0, a1), (b0, b1) = block["ci_mc"]
            assert a0 <= block["ci"][0] <= a1 and b0 <= block["ci"][1] <= b1
            assert block["edge"] == ((a0 <= 0 <= a1 and a0 < a1) or (b0 <= 0 <= b1 and b0 < b1))
            seen.append(block["edge"])
    assert any(seen) and not all(seen)      # the sweep crosses the edge: both cases occur

    edge = {"diff": 0.05, "ci": [0.004, 0.1], "p_better": 0.97, "edge": True,
            "ci_mc": [[-0.002, 0.01], [0.09, 0.11]]}
    line = _versus_prior(0.6, 0.55, edge, "95%")[0]
    assert "above the prior" in line and "at the edge" in line and "score.bootstrap" in line
    assert "at the edge" not in _versus_prior(0.6, 0.55, {**edge, "edge": False}, "95%")[0]
    assert "at the edge" in _errors_versus_prior({"range_mae": edge}, "95%")[0]


def test_report_judges_each_weather_against_the_prior_by_its_paired_ci():
    from stages.captioning.report import _weathers_versus_prior

    def paired(diff, lo, hi, edge=False):
        return {"diff": diff, "ci": [lo, hi], "edge": edge}

    scores = {"sequences_per_weather": {"fog": 3, "normal": 2},
              "vs_prior": {"per_weather": {"fog": paired(0.3, 0.1, 0.5),
                                           "normal": paired(-0.02, -0.1, 0.1)}},
              "vs_prior_mae": {"range_mae": {"per_weather": {"fog": paired(-15.0, -19.0, -11.0),
                                                             "normal": paired(2.0, 0.5, 4.0)}},
                               "azimuth_mae": {"per_weather": {
                                   "fog": paired(-1.6, -7.1, 1.3),
                                   "normal": paired(-0.5, -1.0, -0.01, edge=True)}}}}
    lines = _weathers_versus_prior(scores, "95%")
    fog = next(x for x in lines if x.startswith("| fog | 3 |"))
    normal = next(x for x in lines if x.startswith("| normal | 2 |"))
    assert fog.split(" | ")[2:] == ["+0.300 [+0.100, +0.500] better",
                                    "-15.0 [-19.0, -11.0] better", "-1.6 [-7.1, +1.3] holds 0 |"]
    assert "+2.0 [+0.5, +4.0] worse" in normal and "better (at the edge)" in normal
    assert _weathers_versus_prior({}, "95%") == []


def test_paired_difference_is_tighter_than_comparing_two_intervals():
    from stages.captioning import bootstrap, metrics

    # Two predictors on the same 200 frames of 4 sequences: b finds what a finds, plus one more
    # object in every 4th frame. Per-frame noise is shared, so the paired interval of the F1
    # difference is narrow and positive while the two F1 intervals overlap.
    rng = np.random.default_rng(0)
    seq = np.repeat([1, 2, 3, 4], 50)
    weather = np.where(seq < 3, "fog", "normal")
    n_gt = rng.integers(1, 4, size=200)
    tp_a = np.minimum(n_gt, rng.integers(0, 3, size=200))
    tp_b = np.minimum(n_gt, tp_a + (np.arange(200) % 4 == 0))

    def stats(tp):
        s = np.zeros((200, len(metrics.STATS)))
        c = {name: i for i, name in enumerate(metrics.STATS)}
        s[:, c["tp"]], s[:, c["n_pred"]], s[:, c["n_gt"]] = tp, np.maximum(tp, 1), n_gt
        s[:, c["frames"]] = 1
        return s

    a, b = stats(tp_a), stats(tp_b)
    d = bootstrap.paired_difference(b, a, weather, seq, n_boot=500, seed=0)
    f1 = [metrics.summarise(x)["f1"] for x in (a, b)]
    assert np.isclose(d["diff"], f1[1] - f1[0]) and d["diff"] > 0
    assert 0 < d["ci"][0] < d["diff"] < d["ci"][1] and d["p_better"] == 1.0
    ci_a, ci_b = (bootstrap.bootstrap(x, weather, seq, 500, 0)["f1"] for x in (a, b))
    assert ci_b[0] < ci_a[1]  # unpaired: the intervals overlap
    assert set(d["per_weather"]) == {"fog", "normal"}
    same = bootstrap.paired_difference(a, a, weather, seq, n_boot=100, seed=0)
    assert same["diff"] == 0 and same["ci"] == [0.0, 0.0] and same["p_better"] == 0.0
    assert same["edge"] is False           # an atom at 0: more replicates cannot move it
