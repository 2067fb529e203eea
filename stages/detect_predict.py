"""`detect_predict` stage: the trained set-prediction head (`detect`) on the val and test frames
(issue 13; docs/detection.md). It is to `detect` what `decode` is to `finetune`: a test-split
edit reruns it, never the head's training (docs/store.md §1.3).

Selection on val only: the confidence threshold that turns detections into captions is the one
with the best val near F1 (`threshold_by`; decision 0223): the caption F1 counting a written
object only when it lies within the near-pair gate of a GT object of its class (unless
`detect_predict.score_threshold` is set). With `class_threshold_min_objects` = N, each class
with at least N val caption objects then gets its own threshold, by the same criterion
(decision 0225). With `truck_by_extent`, `detect`'s
truck classifier (`stages.detection.extent`) first re-decides each Sedan or Bus or Truck
detection, at the logit threshold with the best val figure at the shared threshold (none, if
none gains; the shared threshold is then chosen again; decision 0228). A detection
within `nms_m` of a higher-scoring one of its class is dropped next (decision 0194). Artifact
files, for the val and test frames:

* `predictions.jsonl` — {frame_id, split, text}: a JSON caption built exactly as the GT ones
  are (same classes, half-up rounding, FOV filter, count, top-k by range), so `score` reads it
  like decode's captions;
* `boxes.jsonl` — {frame_id, split, boxes: [{class, score, x, y, l, w, heading_deg, range_m,
  azimuth_deg}]}, every query above `min_box_score`, for BEV AP;
* `config.json` — the threshold (and any class thresholds, the truck logit threshold), the val
  figures they were chosen on and the head's key.

A frame `project` wrote as NaN (decision 0160) gets an empty caption with `no_input` and no
boxes, so it stays among the scored frames.
"""
from __future__ import annotations

import json
import sys
import time
from collections import Counter
from pathlib import Path

from artifacts.view import Artifact
from schemas.captions import CaptionsConfig
from schemas.detect_predict import DetectPredictConfig
from stages.common.frames import read_frames
from stages.detection import extent
from stages.detection.head import (CLASSES, CONFIG_FILE, Memory, caption_text,
                                   check_objects, one_thread, predict, radar_axes,
                                   radar_frame_ids, radar_set, radar_stats, suppress)
from typing import Annotated, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `detect_predict` reads (stages/common/inputs.py)."""
    ingest: Annotated[Artifact, Reads("val", "test")]
    project: Annotated[Artifact, Reads("val", "test")]
    align: Artifact
    detect: Artifact

SPLITS = ("val", "test")
THRESHOLDS = tuple(round(0.05 * i, 2) for i in range(1, 20))
# `threshold_by` -> the `caption_scores` figure a threshold is chosen by
CRITERION = {"near_f1": "near_f1", "caption_f1": "f1"}
PROBES = ("probe_count_rmse", "probe_count_rmse_mean_baseline", "probe_bus_truck_acc",
          "probe_bus_truck_acc_majority_baseline")


def _gt_objects(frames: list[dict], captions: CaptionsConfig) -> list:
    from stages.captioning import parse, render

    return [parse.parse(render.json_caption(*render.select(
        f["objects"], top_k=captions.top_k, max_range_m=captions.max_range_m,
        max_abs_azimuth_deg=captions.max_abs_azimuth_deg), with_count=captions.json_count),
        "json", captions.top_k).objects for f in frames]


def written(dets: list[dict], threshold: float,
            class_thresholds: dict[str, float] | None = None) -> list[dict]:
    """The detections at or above their class's threshold (`class_thresholds`, by K-RADAR
    class name), or `threshold` for a class without one."""
    own = class_thresholds or {}
    return [d for d in dets if d["score"] >= own.get(d["class"], threshold)]


def caption_scores(frames: list[dict], dets: list[list[dict]], threshold: float,
                   captions: CaptionsConfig, gt: list | None = None,
                   class_thresholds: dict[str, float] | None = None) -> dict:
    """Caption metrics (F1, range and azimuth MAE on matched objects, ...) of the head's
    captions at `threshold` (and `class_thresholds`) against the GT captions of the same
    frames (`gt`: their parsed objects, when already known)."""
    from stages.captioning import metrics, parse

    gt = _gt_objects(frames, captions) if gt is None else gt
    pred = [parse.parse(caption_text(written(d, threshold, class_thresholds), 0.0, captions),
                        "json", captions.top_k).objects for d in dets]
    stats = metrics.frame_stats(gt, pred)
    return {**metrics.summarise(stats), "near_f1": near_f1(stats)}


def near_f1(stats) -> float:
    """The caption F1 with a written object counted as found only when it is a near pair
    (within decision 0212's gate, 4 m and 8°, of a GT object of its class): a detector's F1
    at a centre-distance gate. The caption F1 also counts a right-class object written in the
    wrong place."""
    from stages.captioning import metrics

    c = dict(zip(metrics.STATS, stats.sum(0)))
    written = c["n_pred"] + c["n_gt"]
    return float(2 * c["near_n"] / written) if written else 0.0


def _gains(m: dict, best: dict, key: str) -> bool:
    """Whether the val figures `m` beat `best` strictly on `key` (a tie keeps the earlier
    choice: the lower threshold, the shared one, the head's own classes)."""
    return (m[key] or 0) > (best[key] or 0) + 1e-12


def choose_threshold(frames, dets, captions: CaptionsConfig,
                     by: str = "near_f1") -> tuple[float, dict]:
    """The confidence threshold with the best val `by` (near_f1 | caption_f1; ties: the
    lower threshold), and the val caption figures at it."""
    key = CRITERION[by]
    gt = _gt_objects(frames, captions)
    best = None
    for t in THRESHOLDS:
        m = caption_scores(frames, dets, t, captions, gt)
        if best is None or _gains(m, best[1], key):
            best = (t, m)
    return best


def choose_class_thresholds(frames, dets, captions: CaptionsConfig, threshold: float,
                            min_objects: int, by: str = "near_f1") -> tuple[dict, dict]:
    """Own thresholds for the classes with at least `min_objects` val caption objects, by
    coordinate ascent on the val `by` from the shared `threshold` (two passes, most frequent
    class first; a class moves only on a strict gain, so a tie keeps the shared threshold),
    and the val caption figures at them. A rare class keeps the shared threshold: a
    threshold fitted to a handful of val objects would fit their noise."""
    from stages.captioning.vocab import class_word

    key = CRITERION[by]
    gt = _gt_objects(frames, captions)
    counts = Counter(o.cls for objs in gt for o in objs)
    own = [c for c in sorted(CLASSES, key=lambda c: -counts[class_word(c)])
           if counts[class_word(c)] >= min_objects]
    chosen: dict[str, float] = {}
    best = caption_scores(frames, dets, threshold, captions, gt)
    for _ in range(2):
        for c in own:
            for t in THRESHOLDS:
                m = caption_scores(frames, dets, threshold, captions, gt, {**chosen, c: t})
                if _gains(m, best, key):
                    chosen, best = {**chosen, c: t}, m
    return chosen, best


def choose_truck_logit(frames, dets_at, threshold: float, captions: CaptionsConfig,
                       by: str, base: dict) -> tuple[float | None, dict]:
    """The logit threshold of the truck classifier (`extent.THRESHOLDS`; `dets_at(t)`: the val
    detections relabelled at t) with the best val `by` at the confidence `threshold`, and the
    val caption figures at it; (None, `base`) when none gains strictly over the head's own
    classes (`base`: their figures)."""
    key = CRITERION[by]
    gt = _gt_objects(frames, captions)
    best: tuple[float | None, dict] = (None, base)
    for t in extent.THRESHOLDS:
        m = caption_scores(frames, dets_at(t), threshold, captions, gt)
        if _gains(m, best[1], key):
            best = (t, m)
    return best


def frame_truck_logits(model: dict, dets: list[list[dict]], memory: Memory, head) -> list:
    """Per frame, per detection: the truck classifier's logit (None for a class other than
    Sedan or Bus or Truck), read from the frames' power as row z-scores against the train rows
    the classifier was fitted on."""
    import torch

    from stages.nn.detr_head import row_z

    z = row_z(memory.radar_power(head.frame_power),
              torch.tensor(model["row_stats"], dtype=torch.float32))
    return extent.vehicle_logits(model, dets, z, radar_axes(memory.radar))


def run(cfg: DetectPredictConfig, inputs: Inputs, out: Path, scratch: Path, *,
        captions: CaptionsConfig) -> dict:
    with one_thread():           # features and prediction alike (decision 0192)
        return _run(cfg, inputs, out, captions)


def _run(cfg: DetectPredictConfig, inputs: Inputs, out: Path,
         captions: CaptionsConfig) -> dict:
    from stages.common.jsonl import write_jsonl
    from stages.detection.metrics import evaluate
    from stages.detection.tokens import load_head
    from stages.training.checkpoint import write_json_atomic
    from stages.training.data import bad_frames, usable

    out = Path(out)
    t0 = time.perf_counter()
    frames = {r["frame_id"]: r for r in read_frames(inputs["ingest"]) if r["split"] in SPLITS}
    check_objects(list(frames.values()))
    available = radar_frame_ids(inputs["project"])
    bad = bad_frames(inputs, "radar")
    ids, masked = {}, {}
    for s in SPLITS:
        ids[s], masked[s] = usable([f for f, r in frames.items()
                                    if r["split"] == s and f in available], bad)
    if not ids["val"]:
        raise ValueError("detect_predict: no val frames with radar data in the project "
                         "artifact (the threshold is chosen on val; check ingest.split)")
    stats = radar_stats(inputs["align"].path)
    encoder, head, head_cfg = load_head(inputs["detect"], inputs["align"],
                                        radar_set(inputs["project"].path, ids["val"][:1], stats))
    trucks = json.loads(inputs["detect"].file(CONFIG_FILE).read_text()).get("truck_classifier")
    if not cfg.truck_by_extent:
        trucks = None
    raw, logits = {}, {}
    for s in SPLITS:
        if ids[s]:
            memory = Memory(radar_set(inputs["project"].path, ids[s], stats), encoder,
                            head_cfg.features, cfg.batch_size, True, s, head_cfg.local)
            raw[s] = predict(head, memory, cfg.batch_size)
            if trucks is not None:
                logits[s] = frame_truck_logits(trucks, raw[s], memory, head)

    def detections(split: str, truck_logit: float | None) -> list[list[dict]]:
        dets = extent.relabel(raw[split], logits.get(split, []), truck_logit,
                              (trucks or {}).get("sizes"))
        return [suppress(d, cfg.nms_m) for d in dets] if cfg.nms_m else dets

    t1 = time.perf_counter()
    val_frames = [frames[f] for f in ids["val"]]

    def threshold_on(dets):
        if cfg.score_threshold is None:
            return choose_threshold(val_frames, dets, captions, cfg.threshold_by)
        return cfg.score_threshold, caption_scores(val_frames, dets, cfg.score_threshold,
                                                   captions)

    threshold, val_caption = threshold_on(detections("val", None))
    truck_logit = None
    if trucks is not None:
        truck_logit, val_caption = choose_truck_logit(
            val_frames, lambda t: detections("val", t), threshold, captions, cfg.threshold_by,
            val_caption)
        if truck_logit is not None:
            threshold, val_caption = threshold_on(detections("val", truck_logit))
    results = {s: detections(s, truck_logit) for s in raw}
    own = {}
    if cfg.class_threshold_min_objects is not None:
        own, val_caption = choose_class_thresholds(val_frames, results["val"], captions,
                                                   threshold, cfg.class_threshold_min_objects,
                                                   cfg.threshold_by)
    val_ap = evaluate([f["objects"] for f in val_frames], results["val"],
                      [f["weather"] for f in val_frames], [f["seq"] for f in val_frames])

    rows, box_rows = [], []
    for split, dets in results.items():
        for fid, d in zip(ids[split], dets):
            rows.append({"frame_id": fid, "split": split,
                         "text": caption_text(written(d, threshold, own), 0.0, captions)})
            box_rows.append({"frame_id": fid, "split": split,
                             "boxes": [b for b in d if b["score"] >= cfg.min_box_score]})
    for split in SPLITS:
        for fid in masked[split]:
            rows.append({"frame_id": fid, "split": split, "text": "", "no_input": "radar"})
            box_rows.append({"frame_id": fid, "split": split, "boxes": []})
    write_jsonl(out / "predictions.jsonl", rows)
    write_jsonl(out / "boxes.jsonl", box_rows)
    print(f"detect_predict: {time.perf_counter() - t0:.1f} s: features + prediction "
          f"{t1 - t0:.1f} s, threshold + val AP {time.perf_counter() - t1:.1f} s",
          file=sys.stderr)
    align_metrics = inputs["align"].outputs.get("metrics", {})
    trained = inputs["detect"].outputs.get("metrics", {})
    metrics = {"val_loss_best": trained.get("val_loss_best"),
               "val_f1": val_caption["f1"], "val_range_mae": val_caption["range_mae"],
               "val_azimuth_mae": val_caption["azimuth_mae"],
               "val_precision": val_caption["precision"], "val_recall": val_caption["recall"],
               "val_near_f1": val_caption["near_f1"],
               **{f"val_ap_{k}": v for k, v in val_ap["overall"].items()},
               **{k: align_metrics.get(k) for k in PROBES}}
    write_json_atomic(out / CONFIG_FILE, {"detect_key": inputs["detect"].key,
                                          "score_threshold": threshold,
                                          "class_thresholds": own,
                                          "truck_logit_threshold": truck_logit,
                                          "metrics": metrics})
    return {"format": "json", "score_threshold": threshold, "class_thresholds": own,
            "truck_logit_threshold": truck_logit,
            "n_frames": {s: len(ids[s]) + len(masked[s]) for s in SPLITS}, "metrics": metrics}
