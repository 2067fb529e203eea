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
within `nms_m` of a higher-scoring one of its class is dropped next (decision 0194). The rule
and its choice are `stages.detection.rule`'s, which Stage 2's head tokens share. Artifact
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

import sys
import time
from pathlib import Path

from artifacts.view import Artifact
from schemas.captions import CaptionsConfig
from schemas.detect_predict import DetectPredictConfig
from stages.detection import rule
from stages.detection.head import CONFIG_FILE, caption_text, one_thread
from typing import Annotated, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `detect_predict` reads (stages/common/inputs.py)."""
    ingest: Annotated[Artifact, Reads("val", "test")]
    project: Annotated[Artifact, Reads("val", "test")]
    align: Artifact
    detect: Artifact

SPLITS = ("val", "test")
PROBES = ("probe_count_rmse", "probe_count_rmse_mean_baseline", "probe_bus_truck_acc",
          "probe_bus_truck_acc_majority_baseline")


def run(cfg: DetectPredictConfig, inputs: Inputs, out: Path, scratch: Path, *,
        captions: CaptionsConfig) -> dict:
    with one_thread():           # features and prediction alike (decision 0192)
        return _run(cfg, inputs, out, captions)


def _run(cfg: DetectPredictConfig, inputs: Inputs, out: Path,
         captions: CaptionsConfig) -> dict:
    from stages.common.jsonl import write_jsonl
    from stages.detection.metrics import evaluate
    from stages.training.checkpoint import write_json_atomic

    out = Path(out)
    t0 = time.perf_counter()
    frames, ids, masked = rule.usable_frames(inputs, SPLITS)
    raw, logits, trucks = rule.head_on_splits(inputs, cfg, ids)

    t1 = time.perf_counter()
    val_frames = [frames[f] for f in ids["val"]]
    chosen, val_caption = rule.choose(cfg, val_frames, raw["val"], logits["val"], trucks,
                                      captions)
    threshold, own, truck_logit = chosen.threshold, chosen.class_thresholds, chosen.truck_logit
    results = {s: chosen.detections(raw[s], logits[s]) for s in raw}
    val_ap = evaluate([f["objects"] for f in val_frames], results["val"],
                      [f["weather"] for f in val_frames], [f["seq"] for f in val_frames])

    rows, box_rows = [], []
    for split, dets in results.items():
        for fid, d in zip(ids[split], dets):
            rows.append({"frame_id": fid, "split": split,
                         "text": caption_text(chosen.written(d), 0.0, captions)})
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
