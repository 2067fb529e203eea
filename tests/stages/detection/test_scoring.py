"""score's head section (caption metrics, paired differences, AP) and the table's head columns."""
from __future__ import annotations

import json

import pytest

from pipeline.table import Variant, VariantResult, gap_table, head_results, render_markdown, \
    TableRequest
from stages.captioning import render
from stages.detection.scoring import read_boxes, report_section, score_head
from stages.common.jsonl import InputError


def _frame(fid, seq, weather, objs):
    count, sel = render.select(objs, top_k=4)
    return {"frame_id": fid, "seq": seq, "split": "test", "weather": weather,
            "json": render.json_caption(count, sel), "prose": render.prose(count, sel),
            "n_objects": count, "objects": [o.as_json() for o in sel]}


def _obj(x, y, cls="Sedan"):
    import math
    return {"class": cls, "x": x, "y": y, "l": 4.5, "w": 1.8, "heading_deg": 0.0,
            "range_m": math.hypot(x, y), "azimuth_deg": math.degrees(math.atan2(y, x))}


def test_head_scores_beside_the_captioner(tmp_path):
    objs = {f"{s}/{i}": [_obj(10 + 5 * i, 1.0 * s), _obj(30, -3, "Bus or Truck")]
            for s in (1, 2) for i in range(4)}
    frames = [_frame(fid, fid.split("/")[0], "fog" if fid.startswith("1") else "rain", o)
              for fid, o in objs.items()]
    det_dir = tmp_path / "detect"
    det_dir.mkdir()
    (det_dir / "predictions.jsonl").write_text("".join(
        json.dumps({"frame_id": f["frame_id"], "text": f["json"]}) + "\n" for f in frames))
    (det_dir / "boxes.jsonl").write_text("".join(
        json.dumps({"frame_id": fid, "boxes": [dict(o, score=0.9) for o in ob]}) + "\n"
        for fid, ob in objs.items()))
    vlm = ['{"count":1,"objects":[{"class":"sedan","azimuth_deg":0,"range_m":50}]}'] * 8
    head, head_stats = score_head(det_dir, {"probe_count_rmse": 1.5}, frames, frames, objs, vlm,
                                  "json", '{"count":0,"objects":[]}', 4, 200, 0, 0.95)
    assert head_stats.shape[0] == len(frames)
    assert head["overall"]["f1"] == pytest.approx(1.0)
    assert head["overall"]["range_mae"] == pytest.approx(0.0, abs=0.5)   # half-up rounding
    assert head["vs_model"]["diff"] > 0 and head["vs_model"]["ci"][0] > 0
    assert head["vs_model_mae"]["range_mae"]["ci"][1] < 0          # the head's ranges are exact
    assert "range MAE (m) head − the captioner" in report_section(head)
    assert head["bev_ap"]["overall"]["Sedan@0.5"] == pytest.approx(1.0)
    assert head["bev_ap"]["per_weather"]["fog"]["Bus or Truck@0.3"] == pytest.approx(1.0)
    assert head["counting"]["count_rmse"] == 0.0
    assert head["model_counting"]["count_rmse"] == pytest.approx(1.0)
    assert "no boxes or confidences" in report_section(head)
    section = report_section(head, {"fog": 1, "rain": 1})
    fog = next(x for x in section.splitlines() if x.startswith("| fog | 1 |"))
    assert fog.split(" | ")[3].endswith("better")                 # F1 − captioner, per weather

    # The table: a 5ch-head column from 5ch-json's score, and the utilisation-gap rows.
    vlm_scores = {"format": "json", "overall": {"f1": 0.3, "range_mae": 12.0,
                                                "azimuth_mae": 7.0, "n_frames": 8},
                  "per_weather": {}, "baselines": {"prior": {"f1": 0.2, "n_frames": 8}},
                  "prior_definition": {"caption": "{}"}, "head": {**head, "encoder_probes": {
                      "probe_count_rmse": 1.5, "probe_bus_truck_acc": 0.8}}}
    results = [VariantResult(Variant("5ch-json", ("captions.format=json",)), key="k" * 64,
                             scores=vlm_scores)]
    heads = head_results(results)
    assert [h.variant.name for h in heads] == ["5ch-head"]
    gap = "\n".join(gap_table([*results, *heads]))
    assert "| 5ch | 1.50" in gap and "Utilisation gap" in gap
    assert "**5ch-head**" in render_markdown(results, TableRequest())


def test_boxes_file_errors_name_the_line(tmp_path):
    path = tmp_path / "boxes.jsonl"
    path.write_text(json.dumps({"frame_id": "1/0", "boxes": [{"class": "Sedan"}]}) + "\n")
    with pytest.raises(InputError, match=r"boxes.jsonl:1: boxes\[0\] lacks score"):
        read_boxes(path, {"1/0": {}})
