"""The `detect` stage: it learns, writes captions and boxes, resumes exactly, runs under DDP,
and trains at K-RADAR's full geometry with the same code."""
from __future__ import annotations

import json

import pytest
import torch

from detect_fixture import build_detect_fixture
from schemas.captions import CaptionsConfig
from schemas.detect import DetectConfig, DetectOutputs
from stages import detect
from stages.captioning import parse
from stages.training.checkpoint import load_checkpoint

SMALL = dict(d_model=32, ffn=64, layers=2, n_queries=6, batch_size=8, eval_every=1, lr=2e-3)


def _dirs(root, name):
    out, scratch = root / f"{name}-out", root / f"{name}-scratch"
    out.mkdir()
    scratch.mkdir()
    return out, scratch


def _rows(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.parametrize("features", ["pyramid", "tokens"])
def test_head_learns_and_writes_captions_and_boxes(detect_small, tmp_path, features):
    out, scratch = _dirs(tmp_path, features)
    cfg = DetectConfig(epochs=12, features=features, **SMALL)
    outputs = detect.run(cfg, detect_small, out, scratch, captions=CaptionsConfig())
    DetectOutputs.model_validate(outputs)
    losses = outputs["val_losses"]
    assert losses[-1] < 0.8 * losses[0]
    assert outputs["steps"] == 12 * (24 // 8)
    assert 0 < outputs["score_threshold"] < 1
    assert outputs["metrics"]["probe_count_rmse"] == 1.0          # carried from align
    preds, boxes = _rows(out / "predictions.jsonl"), _rows(out / "boxes.jsonl")
    assert {r["split"] for r in preds} == {"val", "test"} and len(preds) == 36
    assert [r["frame_id"] for r in preds] == [r["frame_id"] for r in boxes]
    for r in preds:
        assert parse.parse(r["text"], "json", 4).status == parse.OK, r["text"]
    b = [x for r in boxes for x in r["boxes"]]
    assert b and all(0.01 <= x["score"] <= 1 and x["l"] > 0 for x in b)
    assert (out / "head.safetensors").is_file()


def test_captions_follow_the_gt_rules():
    dets = [{"class": "Sedan", "score": 0.9, "range_m": 30.4, "azimuth_deg": -2.5},
            {"class": "Bus or Truck", "score": 0.8, "range_m": 12.5, "azimuth_deg": 10.0},
            {"class": "Sedan", "score": 0.7, "range_m": 90.0, "azimuth_deg": 0.0},   # > 80 m
            {"class": "Sedan", "score": 0.2, "range_m": 5.0, "azimuth_deg": 0.0}]    # low score
    text = detect.caption_text(dets, 0.5, CaptionsConfig(top_k=4))
    assert json.loads(text) == {"count": 2, "objects": [
        {"class": "truck", "azimuth_deg": 10, "range_m": 13},
        {"class": "sedan", "azimuth_deg": -3, "range_m": 30}]}


def test_killed_training_resumes_exactly(detect_small, tmp_path, monkeypatch):
    cfg = DetectConfig(epochs=3, checkpoint_every=2, **SMALL)
    out, scratch = _dirs(tmp_path, "whole")
    detect.run(cfg, detect_small, out, scratch, captions=CaptionsConfig())
    whole = load_checkpoint(scratch)[0]

    out2, scratch2 = _dirs(tmp_path, "killed")
    job = detect.plan(cfg, detect_small, scratch2, CaptionsConfig())
    from stages.nn import detr_head

    real, calls = detr_head.SetCriterion.forward, {"n": 0}

    def dying(self, outputs, targets, *rest):
        if torch.is_grad_enabled():
            calls["n"] += 1
            if calls["n"] == 6:
                raise KeyboardInterrupt("killed")
        return real(self, outputs, targets, *rest)

    monkeypatch.setattr(detr_head.SetCriterion, "forward", dying)
    with pytest.raises(KeyboardInterrupt):
        detect.train(job)
    assert load_checkpoint(scratch2)[1]["step"] == 4
    monkeypatch.setattr(detr_head.SetCriterion, "forward", real)
    detect.run(cfg, detect_small, out2, scratch2, captions=CaptionsConfig())
    resumed, meta = load_checkpoint(scratch2)
    assert meta["resumed_from"] == [4]
    for k, v in whole.items():
        assert torch.equal(v, resumed[k]), k
    assert (out / "predictions.jsonl").read_text() == (out2 / "predictions.jsonl").read_text()


def test_finetuning_the_encoder_changes_it(detect_small, tmp_path):
    out, scratch = _dirs(tmp_path, "ft")
    cfg = DetectConfig(epochs=1, finetune_encoder=True, **SMALL)
    outputs = detect.run(cfg, detect_small, out, scratch, captions=CaptionsConfig())
    assert outputs["trainable_params"] > 11_000_000           # encoder + head
    from safetensors.torch import load_file

    from stages.training.checkpoint import load_align

    tuned = load_file(str(out / "head.safetensors"))
    enc, _, _ = load_align(detect_small["align"].path)
    key = "backbone.conv1.weight"
    assert not torch.equal(tuned[f"encoder.{key}"], enc.state_dict()[key])


def test_two_processes_follow_one(detect_small, tmp_path):
    cfg1 = DetectConfig(epochs=2, **SMALL)
    cfg2 = DetectConfig(epochs=2, nproc=2, **SMALL)
    o1 = detect.run(cfg1, detect_small, *_dirs(tmp_path, "one"), captions=CaptionsConfig())
    o2 = detect.run(cfg2, detect_small, *_dirs(tmp_path, "two"), captions=CaptionsConfig())
    # The loss denominators are those of the global batch (all-reduced, as DETR's box count),
    # so N ranks follow the one-process trajectory up to float summation order.
    assert o2["val_losses"] == pytest.approx(o1["val_losses"], rel=1e-4)


def test_full_kradar_geometry_trains_with_the_same_code(tmp_path):
    # The paper profile's input: 5 channels × 256 range × 107 azimuth bins (0.46 m bins).
    arts = build_detect_fixture(tmp_path / "full", frames_per_seq=4, shape=(5, 256, 107),
                                range_bin_m=0.462890625, chunk=2)
    out, scratch = _dirs(tmp_path, "full")
    cfg = DetectConfig(epochs=2, features="pyramid", **{**SMALL, "batch_size": 4})
    outputs = detect.run(cfg, arts, out, scratch, captions=CaptionsConfig())
    assert outputs["n_memory_cells"] == [32 * 14, 16 * 7, 8 * 4]   # layer2, layer3, layer4
    assert all(v == v for v in outputs["val_losses"])               # finite
    assert len(_rows(out / "boxes.jsonl")) == 12
