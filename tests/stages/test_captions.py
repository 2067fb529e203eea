"""The `captions` stage on a hand-made frames.jsonl."""
from __future__ import annotations

import json

import pytest

from artifacts.view import Artifact
from schemas.captions import CaptionsConfig
from stages import captions
from stages.common.jsonl import InputError

FRAMES = [
    {"frame_id": "38/00001", "seq": 38, "split": "test", "weather": "fog",
     "objects": [{"class": "Sedan", "range_m": 22.2, "azimuth_deg": 25.0},
                 {"class": "Sedan", "range_m": 12.8, "azimuth_deg": -9.4},
                 {"class": "Pedestrian", "range_m": 85.0, "azimuth_deg": 0.0}]},
    {"frame_id": "38/00002", "seq": 38, "split": "test", "weather": "fog", "objects": []},
]


def _ingest(tmp_path, frames):
    d = tmp_path / "ingest"
    d.mkdir(parents=True)
    (d / "frames.jsonl").write_text("".join(json.dumps(f) + "\n" for f in frames))
    return Artifact("ingest", "k" * 64, d, {"outputs": {"n_frames": len(frames)}})


def _run(tmp_path, frames, **cfg):
    out = tmp_path / "out"
    out.mkdir(parents=True)
    outputs = captions.run(CaptionsConfig(**cfg), {"ingest": _ingest(tmp_path, frames)}, out,
                           tmp_path / "scratch")
    rows = [json.loads(line) for line in (out / "captions.jsonl").read_text().splitlines()]
    return outputs, rows


def test_captions_rows_and_outputs(tmp_path):
    outputs, rows = _run(tmp_path, FRAMES, format="prose")
    assert outputs["format"] == "prose" and outputs["n_frames"] == 2 and outputs["top_k"] == 4
    assert outputs["class_words"]["Bus or Truck"] == "truck"
    assert outputs["n_objects_fov"] == 2
    r = rows[0]
    assert set(r) == {"frame_id", "seq", "split", "weather", "prose", "json", "n_objects",
                      "objects"}
    assert r["prose"] == ("There are 2 objects. Closest: a sedan slightly to the right at 13 m, "
                          "a sedan to the left at 22 m.")
    assert json.loads(r["json"]) == {"count": 2, "objects": [
        {"class": "sedan", "azimuth_deg": -9, "range_m": 13},
        {"class": "sedan", "azimuth_deg": 25, "range_m": 22}]}
    assert r["objects"][0] == {"class": "sedan", "range_m": 12.8, "azimuth_deg": -9.4,
                               "sector": "slightly right"}
    assert rows[1]["prose"] == "There are no objects." and rows[1]["n_objects"] == 0


def test_captions_config_changes_text(tmp_path):
    _, rows = _run(tmp_path, FRAMES, top_k=1, json_count=False,
                   prose={"many": "{count} objects, nearest: {objects}."})
    assert rows[0]["prose"] == "2 objects, nearest: a sedan slightly to the right at 13 m."
    assert json.loads(rows[0]["json"]) == {"objects": [
        {"class": "sedan", "azimuth_deg": -9, "range_m": 13}]}


def test_captions_deterministic(tmp_path):
    assert _run(tmp_path / "a", FRAMES) == _run(tmp_path / "b", FRAMES)


def test_unknown_class_names_file_and_line(tmp_path):
    bad = [FRAMES[1], {**FRAMES[0], "objects": [{"class": "Tram", "range_m": 5,
                                                 "azimuth_deg": 0}]}]
    with pytest.raises(InputError, match=r"frames\.jsonl:2: unknown K-RADAR class 'Tram'"):
        _run(tmp_path, bad)
    with pytest.raises(InputError, match=r"frames\.jsonl:1: missing key\(s\) weather"):
        _run(tmp_path / "x", [{k: v for k, v in FRAMES[0].items() if k != "weather"}])
