"""The `detect` and `detect_predict` stages: the head learns, its predictions are captions and
boxes, training resumes exactly, runs under DDP, and trains at K-RADAR's full geometry with the
same code."""
from __future__ import annotations

import json

import pytest
import torch

from detect_fixture import build_detect_fixture
from schemas.captions import CaptionsConfig
from artifacts.view import Artifact
from schemas.detect import DetectConfig, DetectOutputs
from schemas.detect_predict import DetectPredictConfig, DetectPredictOutputs
from stages import detect, detect_predict
from stages.detection import rule
from stages.captioning import parse
from stages.detection.head import caption_text
from stages.training.checkpoint import load_checkpoint

SMALL = dict(d_model=32, ffn=64, layers=2, n_queries=6, batch_size=8, eval_every=1, lr=2e-3,
             nproc=1)


def _dirs(root, name):
    out, scratch = root / f"{name}-out", root / f"{name}-scratch"
    out.mkdir()
    scratch.mkdir()
    return out, scratch


def _rows(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def _train_and_predict(cfg, arts, root, name, predict_cfg=None):
    """(training outputs, prediction outputs, prediction dir) of detect then detect_predict."""
    out, scratch = _dirs(root, name)
    trained = detect.run(cfg, arts, out, scratch, captions=CaptionsConfig())
    pout, pscratch = _dirs(root, f"{name}-predict")
    head = Artifact("detect", "d" * 64, out, {"outputs": trained})
    predicted = detect_predict.run(predict_cfg or DetectPredictConfig(),
                                   {**arts, "detect": head}, pout, pscratch,
                                   captions=CaptionsConfig())
    return trained, predicted, pout


@pytest.mark.parametrize("features", ["pyramid", "tokens"])
def test_head_learns_and_writes_captions_and_boxes(detect_small, tmp_path, features):
    cfg = DetectConfig(epochs=12, features=features, **SMALL)
    outputs, predicted, out = _train_and_predict(cfg, detect_small, tmp_path, features)
    DetectOutputs.model_validate(outputs)
    DetectPredictOutputs.model_validate(predicted)
    assert set(outputs["targets_below_min_z"]) == {"train", "val"}      # decision 0221
    losses = outputs["val_losses"]
    assert losses[-1] < 0.8 * losses[0]
    assert outputs["steps"] == 12 * (24 // 8)
    assert 0 < predicted["score_threshold"] < 1
    assert predicted["n_frames"] == {"val": 12, "test": 24}
    assert predicted["metrics"]["probe_count_rmse"] == 1.0          # carried from align
    assert predicted["metrics"]["val_loss_best"] == outputs["metrics"]["val_loss_best"]
    preds, boxes = _rows(out / "predictions.jsonl"), _rows(out / "boxes.jsonl")
    assert {r["split"] for r in preds} == {"val", "test"} and len(preds) == 36
    assert [r["frame_id"] for r in preds] == [r["frame_id"] for r in boxes]
    for r in preds:
        assert parse.parse(r["text"], "json", 4).status == parse.OK, r["text"]
    b = [x for r in boxes for x in r["boxes"]]
    assert b and all(0.01 <= x["score"] <= 1 and x["l"] > 0 for x in b)
    assert (tmp_path / f"{features}-out" / "head.safetensors").is_file()


def test_the_head_trains_on_train_and_val_only(detect_small, tmp_path):
    # detect reads no test frame: with the test sequences gone its head is bit-identical, and a
    # fixed threshold or box floor is prediction only (detect_predict), no retraining.
    cfg = DetectConfig(epochs=2, **SMALL)
    no_test = {**detect_small,
               "ingest": Artifact("ingest", "j" * 64, tmp_path / "no-test-ingest", {})}
    (tmp_path / "no-test-ingest").mkdir()
    (tmp_path / "no-test-ingest" / "frames.jsonl").write_text("".join(
        line + "\n" for line in (detect_small["ingest"].path / "frames.jsonl").read_text()
        .splitlines() if json.loads(line)["split"] != "test"))
    a, _, _ = _train_and_predict(cfg, detect_small, tmp_path, "all")
    b, p, pout = _train_and_predict(cfg, no_test, tmp_path, "no-test",
                                    DetectPredictConfig(score_threshold=0.5, min_box_score=0.2))
    assert (tmp_path / "all-out" / "head.safetensors").read_bytes() == \
        (tmp_path / "no-test-out" / "head.safetensors").read_bytes()
    assert a["val_losses"] == b["val_losses"]
    assert p["score_threshold"] == 0.5 and p["n_frames"] == {"val": 12, "test": 0}
    assert all(x["score"] >= 0.2 for r in _rows(pout / "boxes.jsonl") for x in r["boxes"])


def test_nms_leaves_no_same_class_pair_closer_than_its_radius(detect_small, tmp_path):
    import math

    cfg = DetectConfig(epochs=1, **SMALL)
    _, _, pout = _train_and_predict(cfg, detect_small, tmp_path, "nms",
                                    DetectPredictConfig(nms_m=6.0, min_box_score=0.0))
    rows = _rows(pout / "boxes.jsonl")
    assert sum(len(r["boxes"]) for r in rows) > 0
    for r in rows:
        for i, a in enumerate(r["boxes"]):
            for b in r["boxes"][i + 1:]:
                assert a["class"] != b["class"] or \
                    math.hypot(a["x"] - b["x"], a["y"] - b["y"]) > 6.0


def test_captions_follow_the_gt_rules():
    dets = [{"class": "Sedan", "score": 0.9, "range_m": 30.4, "azimuth_deg": -2.5},
            {"class": "Bus or Truck", "score": 0.8, "range_m": 12.5, "azimuth_deg": 10.0},
            {"class": "Sedan", "score": 0.7, "range_m": 90.0, "azimuth_deg": 0.0},   # > 80 m
            {"class": "Sedan", "score": 0.2, "range_m": 5.0, "azimuth_deg": 0.0}]    # low score
    text = caption_text(dets, 0.5, CaptionsConfig(top_k=4))
    assert json.loads(text) == {"count": 2, "objects": [
        {"class": "truck", "azimuth_deg": 10, "range_m": 13},
        {"class": "sedan", "azimuth_deg": -3, "range_m": 30}]}


def test_the_threshold_counts_objects_where_they_are_by_default():
    """Decision 0223. Frame a: the head's only Sedan is 30 m from the GT one; frame b: a sure
    Sedan where the GT one is and an unsure one 30 m off. At 0.30 the caption F1 counts both
    unsure Sedans (their class is right: 0.8 against 0.67 at 0.35); the near F1 counts neither
    (0.4 against 0.67), so it keeps only the sure one."""
    def sedan(range_m, score=None):
        return {"class": "Sedan", "range_m": range_m, "azimuth_deg": 0.0,
                **({} if score is None else {"score": score})}

    frames = [{"objects": [sedan(20.0)]}, {"objects": [sedan(30.0)]}]
    dets = [[sedan(50.0, 0.3)], [sedan(30.0, 0.9), sedan(60.0, 0.3)]]
    caps = CaptionsConfig(top_k=4)
    t_caption, m_caption = rule.choose_threshold(frames, dets, caps, "caption_f1")
    t_near, m_near = rule.choose_threshold(frames, dets, caps)
    assert t_caption == 0.05 and m_caption["f1"] == pytest.approx(0.8)
    assert m_caption["near_f1"] == pytest.approx(0.4)
    assert t_near == 0.35 and m_near["near_f1"] == pytest.approx(2 / 3)
    assert m_near["f1"] == pytest.approx(2 / 3) and m_near["range_mae"] == 0
    assert DetectPredictConfig().threshold_by == "near_f1"


def test_a_class_gets_its_own_threshold_only_where_val_gains():
    """Decision 0225. Both frames: a sure Sedan and an unsure Bus or Truck where the GT ones
    are, and an unsure Sedan 30+ m from any object. One threshold must keep or drop the unsure
    pair together (near F1 0.8 at 0.30 and below); a Sedan threshold of 0.35 drops the stray
    Sedan alone (1.0). The Truck keeps the shared threshold (raising it only loses), and with
    fewer val objects of a class than the minimum no class gets its own."""
    def obj(cls, range_m, score=None):
        return {"class": cls, "range_m": range_m, "azimuth_deg": 0.0,
                **({} if score is None else {"score": score})}

    frames = [{"objects": [obj("Sedan", 20.0), obj("Bus or Truck", 40.0)]},
              {"objects": [obj("Sedan", 30.0), obj("Bus or Truck", 50.0)]}]
    dets = [[obj("Sedan", 20.0, 0.9), obj("Bus or Truck", 40.0, 0.3), obj("Sedan", 70.0, 0.3)],
            [obj("Sedan", 30.0, 0.9), obj("Bus or Truck", 50.0, 0.3), obj("Sedan", 5.0, 0.3)]]
    caps = CaptionsConfig(top_k=4)
    shared, m_shared = rule.choose_threshold(frames, dets, caps)
    assert shared == 0.05 and m_shared["near_f1"] == pytest.approx(0.8)
    own, m_own = rule.choose_class_thresholds(frames, dets, caps, shared, 2)
    assert own == {"Sedan": 0.35} and m_own["near_f1"] == pytest.approx(1.0)
    assert m_own["precision"] == 1.0 and m_own["recall"] == 1.0
    assert rule.choose_class_thresholds(frames, dets, caps, shared, 3)[0] == {}
    assert DetectPredictConfig().class_threshold_min_objects is None


def test_class_thresholds_write_the_captions(detect_small, tmp_path):
    cfg = DetectConfig(epochs=1, **SMALL)
    _, predicted, pout = _train_and_predict(
        cfg, detect_small, tmp_path, "own",
        DetectPredictConfig(class_threshold_min_objects=1, min_box_score=0.0))
    saved = json.loads((pout / "config.json").read_text())
    own, shared = saved["class_thresholds"], saved["score_threshold"]
    assert own == predicted["class_thresholds"] and shared == predicted["score_threshold"]
    caps = CaptionsConfig()
    for text, boxes in zip(_rows(pout / "predictions.jsonl"), _rows(pout / "boxes.jsonl")):
        kept = rule.written(boxes["boxes"], shared, own)
        assert text["text"] == caption_text(kept, 0.0, caps)
        assert all(b["score"] >= own.get(b["class"], shared) for b in kept)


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
    assert (out / "head.safetensors").read_bytes() == (out2 / "head.safetensors").read_bytes()


def test_finetuning_the_encoder_changes_it(detect_small, tmp_path):
    cfg = DetectConfig(epochs=1, finetune_encoder=True, **SMALL)
    outputs, _, _ = _train_and_predict(cfg, detect_small, tmp_path, "ft")
    assert outputs["trainable_params"] > 11_000_000           # encoder + head
    from safetensors.torch import load_file

    from stages.training.checkpoint import load_align

    out = tmp_path / "ft-out"
    tuned = load_file(str(out / "head.safetensors"))
    enc, _, _ = load_align(detect_small["align"].path)
    key = "backbone.conv1.weight"
    assert not torch.equal(tuned[f"encoder.{key}"], enc.state_dict()[key])
    # detect_predict predicts with the tuned encoder, not align's
    head = Artifact("detect", "d" * 64, out, {"outputs": outputs})
    from stages.detection.head import radar_set, radar_stats
    from stages.detection.tokens import load_head

    radar = radar_set(detect_small["project"].path, ["3/00000"],
                      radar_stats(detect_small["align"].path))
    used, _, _ = load_head(head, detect_small["align"], radar)
    assert torch.equal(used.state_dict()[key], tuned[f"encoder.{key}"])


def test_two_processes_follow_one(detect_small, tmp_path):
    cfg1 = DetectConfig(epochs=2, **SMALL)
    cfg2 = DetectConfig(**{**SMALL, "epochs": 2, "nproc": 2})
    o1 = detect.run(cfg1, detect_small, *_dirs(tmp_path, "one"), captions=CaptionsConfig())
    o2 = detect.run(cfg2, detect_small, *_dirs(tmp_path, "two"), captions=CaptionsConfig())
    # The loss denominators are those of the global batch (all-reduced, as DETR's box count),
    # so N ranks follow the one-process trajectory up to float summation order.
    assert o2["val_losses"] == pytest.approx(o1["val_losses"], rel=1e-4)


def test_full_kradar_geometry_trains_with_the_same_code(tmp_path):
    # The paper profile's input: 5 channels × 256 range × 107 azimuth bins (0.46 m bins).
    arts = build_detect_fixture(tmp_path / "full", frames_per_seq=4, shape=(5, 256, 107),
                                range_bin_m=0.462890625, chunk=2)
    cfg = DetectConfig(epochs=2, features="pyramid", **{**SMALL, "batch_size": 4})
    outputs, _, pout = _train_and_predict(cfg, arts, tmp_path, "full")
    assert outputs["n_memory_cells"] == [32 * 14, 16 * 7, 8 * 4]   # layer2, layer3, layer4
    assert all(v == v for v in outputs["val_losses"])               # finite
    assert len(_rows(pout / "boxes.jsonl")) == 12


def test_the_visibility_gate_reads_the_same_power_with_any_local_map(detect_small, tmp_path):
    """`detect.target_min_z` (decision 0221) measures objects on the radar frame: from the
    feature cache with `local: input`, read afresh otherwise (the paper profile's layer1)."""
    from stages.detection.head import load_encoder
    from stages.nn.detr_head import frame_power

    encoder = load_encoder(detect_small["align"].path)
    power = {}
    for local in ("input", "stem"):
        cfg = DetectConfig(local=local, proposals="peaks" if local == "input" else "cells",
                           **SMALL)
        job = detect.plan(cfg, detect_small, tmp_path, CaptionsConfig())
        power[local] = detect.job_memories(job, encoder)["train"].radar_power(frame_power)
    assert power["input"].shape[0] == 24 and power["input"].dim() == 3
    assert torch.allclose(power["input"], power["stem"])


def test_the_truck_classifier_is_fitted_on_train_and_its_threshold_chosen_on_val(
        detect_small, tmp_path):
    """Decision 0228: `detect` fits the classifier on the train targets (the fixture's trucks
    are the brighter blobs), `detect_predict` re-decides only Sedan-or-Truck detections, at a
    logit threshold of its grid (or none), and `truck_by_extent: false` keeps the head's
    classes."""
    from stages.detection import extent

    cfg = DetectConfig(epochs=2, **SMALL)
    out, scratch = _dirs(tmp_path, "trucks")
    trained = detect.run(cfg, detect_small, out, scratch, captions=CaptionsConfig())
    model = json.loads((out / "config.json").read_text())["truck_classifier"]
    assert model["n_truck"] >= extent.MIN_OBJECTS and model["n_sedan"] >= extent.MIN_OBJECTS
    assert model["train_auc"] > 0.8 and len(model["row_stats"]) == 2
    (truck_l, truck_w), (sedan_l, sedan_w) = model["sizes"]["Bus or Truck"], model["sizes"]["Sedan"]
    assert truck_l > sedan_l > 0 and truck_w > 0 and sedan_w > 0
    assert trained["metrics"]["truck_classifier_val_auc"] == model["val_auc"]
    head = Artifact("detect", "d" * 64, out, {"outputs": trained})
    boxes, f1 = {}, {}
    for on in (True, False):
        pout, pscratch = _dirs(tmp_path, f"predict-{on}")
        predicted = detect_predict.run(
            DetectPredictConfig(truck_by_extent=on, nms_m=None, min_box_score=0.0,
                                score_threshold=0.5),
            {**detect_small, "detect": head}, pout, pscratch, captions=CaptionsConfig())
        boxes[on] = [b for r in _rows(pout / "boxes.jsonl") for b in r["boxes"]]
        f1[on] = predicted["metrics"]["val_f1"]
        tau = predicted["truck_logit_threshold"]
        assert tau == json.loads((pout / "config.json").read_text())["truck_logit_threshold"]
        # the fixture's head, two epochs in, calls the bright blobs Sedan: relabelling gains
        assert (tau is None) if not on else (tau in extent.THRESHOLDS)
    assert f1[True] > f1[False]
    assert len(boxes[True]) == len(boxes[False]) > 0
    changed = 0
    for a, b in zip(boxes[True], boxes[False]):
        box = ("class", "l", "w")
        assert {k: v for k, v in a.items() if k not in box} == \
            {k: v for k, v in b.items() if k not in box}
        if a["class"] != b["class"]:            # re-decided: the class's train median size
            assert {a["class"], b["class"]} == set(extent.VEHICLES)
            assert [a["l"], a["w"]] == model["sizes"][a["class"]]
            changed += 1
        else:
            assert (a["l"], a["w"]) == (b["l"], b["w"])
    assert changed
