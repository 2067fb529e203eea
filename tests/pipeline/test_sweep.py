"""Weather severity (stages/kradar/weather.py) and `pipeline sweep` (pipeline/sweep.py,
decision 0210): the severity acts on each sensor by its physics, named weathers keep their
frames, sweep sequences change no training key, and a sweep after a run trains nothing and
computes only the levels it has not computed before."""
from __future__ import annotations

import hashlib
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from cli_run import pipeline

from pipeline.errors import PipelineError
from pipeline.sweep import (EVALUATION_STAGES, SweepRequest, level_sets, parse_levels,
                            runnable, sequence_id)
from stages.kradar import weather


# -- the physics -------------------------------------------------------------------------------

def _camera_contrast(visibility_m: float) -> tuple[float, float]:
    """(RMS contrast of the left eye, mean |I - airlight| over two cars at 25 and 60 m: the
    Koschmieder contrast, (J - A) t) of one rendered day frame in fog."""
    from stages.kradar import camera
    from stages.kradar.geometry import geometry
    from stages.kradar.scene import Conditions

    geo = geometry("demo")
    cars = [{"class": "Sedan", "x": x, "y": y, "z": -0.6 + 0.75, "l": 4.6, "w": 1.9, "h": 1.5,
             "heading_deg": 0.0} for x, y in ((25.0, 0.0), (60.0, -3.4))]
    mask = np.zeros((geo.cam_height, geo.cam_width), bool)
    for car in cars:
        u0, u1, v0, v1 = camera._project_box(car, *geo.intrinsics, geo.cam_width, geo.cam_height)
        mask[v0:v1, u0:u1] = True
    cond = Conditions(1, "urban", "day", "fog", 2.0, severity=visibility_m)
    grey = camera.render(geo, cars, cond, np.random.default_rng(0))[:, : geo.cam_width]
    grey = grey.astype(float).mean(axis=2) / 255
    airlight = weather.camera("fog", visibility_m)[1]
    return float(grey.std()), float(np.abs(grey[mask] - airlight).mean())


def test_fog_severity_monotonically_lowers_camera_contrast():
    levels = [5000, 2000, 500, 200, 100, 50, 20]
    rms, objects = zip(*(_camera_contrast(v) for v in levels))
    assert all(a > b for a, b in zip(rms, rms[1:])), rms
    assert all(a > b for a, b in zip(objects, objects[1:])), objects
    assert objects[-1] < 0.2 * objects[0], objects  # dense fog: the cars all but vanish
    # Koschmieder: t = exp(-beta d), beta = 2.996 / visibility: 5 % contrast at the visibility
    assert weather.contrast_transmission("fog", 100.0, 100.0) == pytest.approx(0.05, rel=0.01)
    t = [weather.contrast_transmission("fog", v, 30.0) for v in levels]
    assert all(a > b for a, b in zip(t, t[1:]))


def test_fog_costs_the_radar_little_at_77_ghz():
    # ITU-R P.840: K_l ~ 3.1 (dB/km)/(g/m^3); thick fog (0.5 g/m^3, ~50 m) ~ 1.6 dB/km
    assert weather.fog_liquid_water(50) == pytest.approx(0.5)
    assert weather.fog_liquid_water(300) == pytest.approx(0.05)
    radome, path, floor, clutter = weather.radar("fog", 20.0)   # denser than any fog named
    assert 2 * path * 0.1 < 1.5 and radome < 2.0 and clutter == 0  # < 1.5 dB over 100 m and back
    losses = [sum(weather.radar("fog", v)[:2]) for v in (2000, 500, 200, 100, 50)]
    assert all(a < b for a, b in zip(losses, losses[1:])), losses


def test_severity_passes_through_the_named_rows():
    """The physical model at a named weather's severity is that weather's table row (which
    named sequences keep using), so the sweep's axis means what the names mean."""
    for name in ("fog", "lightsnow", "heavysnow"):
        fam, sev = weather.NAMED_SEVERITY[name]
        assert weather.family(name) == fam
        for got, want in zip(weather.camera(name, sev), weather.WEATHER_CAMERA[name]):
            assert got == pytest.approx(want, rel=0.02, abs=1e-9), (name, "camera")
        for got, want in zip(weather.radar(name, sev), weather.WEATHER_RADAR[name]):
            assert got == pytest.approx(want, rel=0.03, abs=1e-9), (name, "radar")
    rates = [0.3, 1.2, 4.0, 10.0]
    streaks = [weather.camera("lightsnow", r)[2] for r in rates]
    radome = [weather.radar("lightsnow", r)[0] for r in rates]
    assert streaks == sorted(streaks) and radome == sorted(radome) and radome[-1] <= 15.0
    with pytest.raises(ValueError, match="rain"):
        weather.radar("rain", 5.0)


def _digest(seq: int) -> str:
    """Decoded content (tesseract values, PNG pixels, text files) of 2 simulated frames."""
    from PIL import Image

    from stages.kradar.matfile import read_arrdrea
    from stages.kradar.simulator import simulate_sequence

    h = hashlib.sha256()
    with tempfile.TemporaryDirectory() as d:
        simulate_sequence(Path(d) / str(seq), "test", seq, 2, 0, frame_stride=5)
        for f in sorted(Path(d).rglob("*")):
            if f.is_file():
                h.update(str(f.relative_to(d)).encode())
                h.update(np.ascontiguousarray(read_arrdrea(f)).tobytes() if f.suffix == ".mat"
                         else np.asarray(Image.open(f)).tobytes() if f.suffix == ".png"
                         else f.read_bytes())
    return h.hexdigest()[:16]


# Digests taken with the simulator before the severity model (main at 654eef8), one sequence
# per named weather: a named weather's frames must not change. If you change the simulator on
# purpose, say so in a decision and update these.
NAMED_FRAMES = {1: "c1b8820956defccd", 21: "ab9d1f75a9a51a34", 28: "0a843204ea1b2e68",
                38: "6f21ef11c2fea6e9", 42: "fe38b897393b361f", 46: "48962b0529fa444d",
                305: "6c8e444e07b43280"}


def test_named_weather_frames_are_unchanged():
    assert {s: _digest(s) for s in NAMED_FRAMES} == NAMED_FRAMES


def test_a_route_redriven_keeps_its_traffic_whatever_the_weather():
    from stages.kradar.scene import conditions
    from stages.kradar.simulator import simulate_sequence

    truth = []
    with tempfile.TemporaryDirectory() as d:
        for sid, sev in ((600001, 2000.0), (600002, 50.0)):
            simulate_sequence(Path(d) / str(sid), "test", sid, 3, 0, frame_stride=5,
                              scene={"route": 38, "weather": "fog", "severity": sev})
            rows = [json.loads(x) for x in (Path(d) / str(sid) / "_sim_truth.jsonl").open()]
            truth.append([(r["frame_id"].split("/")[1], r["objects"]) for r in rows])
            assert (Path(d) / str(sid) / "description.txt").read_text().endswith(",fog")
    assert truth[0] == truth[1]
    cond = conditions(600001, 0, {"route": 46, "weather": "lightsnow", "severity": 2.0})
    assert (cond.road, cond.time, cond.route, cond.severity) == ("highway", "night", 46, 2.0)


# -- the sweep's configs -------------------------------------------------------------------------

@pytest.mark.parametrize("text, named", [("2000,abc", "'abc'"), ("500,-5", "'-5'"),
                                         ("0", "'0'"), ("", "no level"), ("50,50", "'50'"),
                                         ("inf", "'inf'")])
def test_bad_levels_name_the_value(text, named):
    with pytest.raises(PipelineError, match=named):
        parse_levels(text, "fog")


def test_bad_levels_on_the_command_line(tmp_path):
    proc = pipeline("sweep", "-c", "test", "--levels", "2000,fifty", store=tmp_path / "s")
    assert proc.returncode == 1
    assert "--levels: 'fifty' is not a number" in proc.stderr and "Traceback" not in proc.stderr


def test_sweep_sequences_change_no_training_key(tmp_path):
    """A level's config (its scenes as the test split) keeps every key of a stage that does
    not run in a sweep, and every existing sequence's per-sequence keys."""
    from artifacts.codehash import CodeHasher
    from pipeline.config import load_config
    from pipeline.plan import plan
    from pipeline.registry import DEFAULT_TABLE as table

    hasher = CodeHasher(tmp_path / "code.json")
    # the paper's Stage 2, which does not read the head, so that the head can stay out
    paper = ["finetune.encoder=radar"]
    base = load_config("test", paper).config
    req = SweepRequest("fog", [200.0], config=Path("test"), sets=paper, table=table)
    sets, ids = level_sets(req, base, 200.0, [38, 18], head=False)
    assert sorted(ids) == [18, 38] and len(set(ids.values())) == 2
    assert ids[38] == sequence_id("fog", 200.0, 38) != sequence_id("fog", 100.0, 38)
    level = load_config("test", [*paper, *sets]).config
    assert sorted(level.ingest.split.test) == sorted(ids.values())
    a, b = plan(base, table, hasher), plan(level, table, hasher)
    for name in a:
        if name in b and not runnable(table, level, name):
            assert a[name].key == b[name].key, name
    assert {"lm_prior", "siglip_prior", "teacher", "align", "finetune"} <= \
        {n for n in b if not runnable(table, level, n)}
    assert set(EVALUATION_STAGES) & set(b) == {"decode", "score"}
    # decode captions only the level's sequences (decode.splits=[test]), not val again
    assert sorted(b["decode"].reads["ingest"]) == sorted(ids.values())
    assert sorted(a["decode"].reads["ingest"]) == [5, 18, 38]
    for name in ("simulate", "ingest", "project"):
        for seq in (1, 2, 5):
            assert a[name].sequences[seq] == b[name].sequences[seq], (name, seq)
    # a second level's scenes do not touch the first level's sequence keys
    sets2, ids2 = level_sets(req, level, 100.0, [38], head=False)
    two = plan(load_config("test", [*paper, *sets, *sets2[:1]]).config, table, hasher)
    assert two["simulate"].sequences[ids[38]] == b["simulate"].sequences[ids[38]]


def test_a_head_stage2_reads_stays_on_in_a_level():
    """With Stage 2 on the head's set predictions (the demo default), a level cannot turn the
    head off: its config would be refused (and decode would lose its input)."""
    from pipeline.config import load_config
    from pipeline.registry import DEFAULT_TABLE as table

    base = load_config("test").config
    assert base.finetune.encoder == "radar_detections"
    req = SweepRequest("fog", [200.0], config=Path("test"), table=table)
    sets, _ = level_sets(req, base, 200.0, [38], head=False)
    assert "detect.enabled=false" not in sets
    assert load_config("test", sets).config.detect.enabled


def test_routes_refuse_trained_on_sequences():
    from pipeline.config import load_config
    from pipeline.sweep import resolve_routes

    cfg = load_config("test").config
    assert resolve_routes(SweepRequest("fog", [50.0]), cfg) == [38]
    with pytest.raises(PipelineError, match="sequence 1 is in the train split"):
        resolve_routes(SweepRequest("fog", [50.0], routes=[1]), cfg)
    with pytest.raises(PipelineError, match="no lightsnow sequence"):
        resolve_routes(SweepRequest("snow", [1.0]), cfg)


def test_sweep_without_a_trained_model_fails_naming_the_command(tmp_path):
    from artifacts.store import Store
    from pipeline.sweep import sweep

    lines: list[str] = []
    req = SweepRequest("fog", [50.0], config=Path("test"), store=Store(tmp_path / "empty"),
                       echo=lines.append)
    with pytest.raises(PipelineError, match="no trained model") as err:
        sweep(req)
    assert "pipeline run --until score -c test" in str(err.value)
    text = "\n".join(lines)
    assert "model 'radar' skipped" in text and "model 'camera' skipped" in text
    assert "pipeline run --until finetune -c test -s finetune.encoder=camera" in text
    assert not (tmp_path / "empty" / "objects").exists()  # nothing ran


# -- a sweep after a run ---------------------------------------------------------------------------

def test_sweep_after_a_run_trains_nothing_and_adds_only_new_levels(built_test_store, tmp_path):
    store = built_test_store.copy(tmp_path / "store")
    out = tmp_path / "out"

    def sweep(levels: str) -> dict:
        proc = pipeline("sweep", "-c", "test", "--levels", levels, "--out", str(out), "--json",
                        store=store, timeout=900)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return json.loads(proc.stdout)

    first = sweep("200,50")
    assert first["training_stages_ran"] == []
    assert first["stages_ran"] == {"simulate": 2, "ingest": 2, "project": 2, "captions": 2,
                                   "decode": 2, "detect_predict": 2, "score": 2}
    assert first["models"] == {"radar": "present", "camera": "skipped"}
    result = json.loads((out / "sweep.json").read_text())
    assert (out / "sweep_fog.png").stat().st_size > 0
    assert result["weather"] == "fog" and result["routes"] == [38]
    radar = result["models"]["radar"]
    assert [r["level"] for r in radar["levels"]] == [200.0, 50.0]
    for r in radar["levels"]:
        assert r["n_frames"] == 6 and r["n_sequences"] == 1 and r["weather"] == "fog"
        assert 0 <= r["f1"] <= 1 and len(r["f1_ci"]) == 2 and "hallucination" in r
        assert {a for n, a in r["actions"].items() if not runnable_name(n)} == {"cached"}
    assert set(radar["slope"]) >= {"value", "ci", "metric", "per"} and len(radar["slope"]["ci"]) == 2
    camera = result["models"]["camera"]
    assert camera["state"] == "skipped" and "finetune.encoder=camera" in camera["command"]
    # detect_predict (decision 0140) applies the trained head to each level: swept, not skipped.
    assert result["head"]["state"].startswith("in scores")
    assert all("head" in r for r in radar["levels"])

    # A third level computes that level only; the other two are found by their keys.
    second = sweep("200,50,100")
    assert second["stages_ran"] == {"simulate": 1, "ingest": 1, "project": 1, "captions": 1,
                                    "decode": 1, "detect_predict": 1, "score": 1}
    levels = json.loads((out / "sweep.json").read_text())["models"]["radar"]["levels"]
    assert [r["score_key"] for r in levels[:2]] == [r["score_key"] for r in radar["levels"]]
    # The refs still name the run the models came from (status and gc keep seeing it)...
    built = {s["name"]: s["key"] for s in built_test_store.summary["stages"]}
    for name in ("ingest", "decode", "score"):
        assert json.loads((store / "refs" / f"{name}.json").read_text())["key"] == built[name]
    # ...and that run is still entirely cached.
    proc = pipeline("run", "-c", "test", "--until", "score", "--json", store=store)
    assert {s["action"] for s in json.loads(proc.stdout)["stages"]} == {"cached"}


def runnable_name(name: str) -> bool:
    return name in ("simulate", "ingest", "project", "captions", *EVALUATION_STAGES)


def test_paired_slope_is_a_least_squares_fit_over_decades(tmp_path):
    from pipeline.sweep import LevelResult, paired_slope, severity_axis
    from stages.captioning.metrics import STATS

    assert [severity_axis("fog", v) for v in (1000, 100, 10)] == pytest.approx([-3, -2, -1])
    assert severity_axis("snow", 10.0) == pytest.approx(1.0)
    levels = []
    for i, (vis, tp) in enumerate(((1000.0, 2), (100.0, 1), (10.0, 0))):  # F1 1.0, 0.5, 0.0
        ids = {38: 600000 + 10 * i, 18: 600001 + 10 * i}
        stats, seq, fid = [], [], []
        for route, sid in ids.items():
            for t in range(4):
                row = np.zeros(len(STATS))
                row[STATS.index("n_gt")] = row[STATS.index("n_pred")] = 2
                row[STATS.index("tp")] = tp if route == 38 or t else max(0, tp - 1)
                stats.append(row), seq.append(str(sid)), fid.append(f"{sid}/{t:05d}")
        path = tmp_path / f"{i}.npz"
        np.savez(path, stats=np.array(stats), seq=np.array(seq), frame_id=np.array(fid))
        levels.append(LevelResult(vis, "fog", ids, f"k{i}", {}, {}, path))
    s = paired_slope("fog", levels, [38, 18], 200, 0, 0.95)
    assert s["n_routes"] == 2 and s["n_frames_per_level"] == 8
    # F1 per level: (16 - 1) / 16, (8 - 1) / 16, 0 -> slope over x = -3, -2, -1
    assert s["value"] == pytest.approx(np.polyfit([-3, -2, -1], [15 / 16, 7 / 16, 0], 1)[0])
    lo, hi = s["ci"]
    assert lo <= s["value"] <= hi < 0
