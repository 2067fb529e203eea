"""What the head writes: the rule that turns its scored queries into a caption's detections,
and its choice on val (`detect_predict`'s settings; decisions 0194, 0223, 0225, 0228).

In order: `detect`'s truck classifier re-decides each Sedan or Bus or Truck detection at a logit
threshold (`stages.detection.extent`), a detection within `nms_m` of a higher-scoring one of its
class is dropped, then (with `nms_iou`) one whose BEV box overlaps a higher-scoring one's at that
IoU, of any class, and the rest are written when their score reaches the confidence threshold
(or their class's own). The thresholds are the ones with the best val figure (`threshold_by`).
`detect_predict` applies the rule to the val and test frames; Stage 2's head tokens state the
detections it writes (`finetune.head_tokens: written`, stages/detection/tokens.py), chosen by
the same code on the same val frames, so both write from one rule.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass

from schemas.captions import CaptionsConfig
from stages.detection import extent
from stages.detection.head import CLASSES, predict, radar_axes, suppress

RULE_FILE = "detection_rule.json"    # in a `finetune` artifact whose head tokens are written
THRESHOLDS = tuple(round(0.05 * i, 2) for i in range(1, 20))
# `threshold_by` -> the `caption_scores` figure a threshold is chosen by
CRITERION = {"near_f1": "near_f1", "caption_f1": "f1"}


@dataclass(frozen=True)
class Rule:
    """The chosen rule: confidence `threshold` (and `class_thresholds` by K-RADAR class name),
    the truck classifier's logit threshold (None: the head's classes) with the class sizes a
    relabelled vehicle takes, the suppression radius and the box-overlap IoU (None: off)."""
    threshold: float
    class_thresholds: dict
    truck_logit: float | None
    nms_m: float | None
    sizes: dict | None = None
    nms_iou: float | None = None

    def detections(self, raw: list[list[dict]], truck_logits: list) -> list[list[dict]]:
        """Every query of each frame, relabelled by the truck classifier and suppressed."""
        dets = extent.relabel(raw, truck_logits, self.truck_logit, self.sizes)
        if self.nms_m:
            dets = [suppress(d, self.nms_m) for d in dets]
        if self.nms_iou:
            dets = [suppress_overlaps(d, self.nms_iou) for d in dets]
        return dets

    def written(self, dets: list[dict]) -> list[dict]:
        return written(dets, self.threshold, self.class_thresholds)

    def to_json(self) -> dict:
        return asdict(self)


def suppress_overlaps(dets: list[dict], min_iou: float) -> list[dict]:
    """`dets` without those whose rotated BEV box overlaps a higher-scoring kept one's at
    `min_iou` or more, whatever the classes: two objects cannot stand on the same ground, and a
    10 m truck written twice has centres further apart than `nms_m` (greedy, in descending
    score; ties keep the earlier one)."""
    import numpy as np

    from stages.detection.metrics import bev_iou

    order = sorted(dets, key=lambda d: -d["score"])
    if len(order) < 2:
        return order
    boxes = [(d["x"], d["y"], d["l"], d["w"], d["heading_deg"]) for d in order]
    xy = np.array([b[:2] for b in boxes], np.float64)
    reach = 0.5 * np.hypot([b[2] for b in boxes], [b[3] for b in boxes])
    # only boxes whose circumscribed circles meet can overlap: the exact IoU for those alone
    close = np.linalg.norm(xy[:, None] - xy[None], axis=-1) < reach[:, None] + reach[None]
    kept: list[int] = []
    for i, box in enumerate(boxes):
        if all(bev_iou(box, boxes[j]) < min_iou for j in kept if close[i, j]):
            kept.append(i)
    return [order[i] for i in kept]


def save_rule(path, rule: Rule, fov: tuple[float, float], val_caption: dict,
              rest: bool = False) -> None:
    """`rule`, the captions' FOV (max range m, max |azimuth| deg), whether the tokens also hold
    the other queries (`rest`, stages.detection.tokens) and the val figures the rule was chosen
    at, as JSON (atomic)."""
    from stages.training.checkpoint import write_json_atomic

    write_json_atomic(path, {"rule": rule.to_json(), "fov": list(fov), "rest": rest,
                             "val": {k: val_caption[k] for k in ("f1", "near_f1", "range_mae",
                                                                 "azimuth_mae")}})


def load_rule(path) -> tuple[Rule, tuple[float, float], bool]:
    """(Rule, FOV, rest) from `save_rule`'s file."""
    import json

    saved = json.loads(open(path).read())
    return Rule(**saved["rule"]), tuple(saved["fov"]), bool(saved.get("rest", False))


def written(dets: list[dict], threshold: float,
            class_thresholds: dict[str, float] | None = None) -> list[dict]:
    """The detections at or above their class's threshold (`class_thresholds`, by K-RADAR
    class name), or `threshold` for a class without one."""
    own = class_thresholds or {}
    return [d for d in dets if d["score"] >= own.get(d["class"], threshold)]


def head_on_splits(inputs, cfg, ids: dict[str, list[str]]) -> tuple[dict, dict, dict | None]:
    """The frozen head (`inputs`: a stage's artifacts with `detect`, `align`, `project`) on the
    frames `ids` (split -> frame ids): (split -> every query of every frame as detections,
    split -> their truck-classifier logits ([] without one), the classifier or None when
    `cfg.truck_by_extent` is off). `cfg`: the DetectPredictConfig."""
    from stages.detection.head import Memory, radar_set, radar_stats
    from stages.detection.tokens import load_head

    stats = radar_stats(inputs["align"].path)
    some = next(f for f in ids.values() if f)[:1]       # the frames' geometry, for the head
    encoder, head, head_cfg = load_head(inputs["detect"], inputs["align"],
                                        radar_set(inputs["project"].path, some, stats))
    trucks = truck_classifier(inputs["detect"], cfg)
    raw, logits = {}, {}
    for split, frame_ids in ids.items():
        if frame_ids:
            memory = Memory(radar_set(inputs["project"].path, frame_ids, stats), encoder,
                            head_cfg.features, cfg.batch_size, True, split, head_cfg.local)
            raw[split] = predict(head, memory, cfg.batch_size)
            logits[split] = (frame_truck_logits(trucks, raw[split], memory, head,
                                                classifier_elevation(trucks, inputs, frame_ids))
                             if trucks is not None else [])
    return raw, logits, trucks


def classifier_elevation(model: dict, inputs, frame_ids: list[str]):
    """The frames' elevation maps when the truck classifier `model` reads them (decision 0253),
    else None (`elevation_set` refuses a `project` artifact without them)."""
    from stages.detection.head import elevation_set

    if not model.get("elevation"):
        return None
    return elevation_set(inputs["project"].path, frame_ids)


def frame_truck_logits(model: dict, dets: list[list[dict]], memory, head,
                       elevation=None) -> list:
    """Per frame, per detection: the truck classifier's logit (None for a class other than
    Sedan or Bus or Truck), read from the frames' power as row z-scores against the train rows
    the classifier was fitted on (and from their elevation maps, `classifier_elevation`)."""
    return truck_logits(model, dets, memory.radar_power(head.frame_power),
                        radar_axes(memory.radar), elevation)


def truck_logits(model: dict, dets: list[list[dict]], power, axes: tuple,
                 elevation=None) -> list:
    """`frame_truck_logits` from the frames' power map (N, h, w) itself."""
    import torch

    from stages.nn.detr_head import row_z

    z = row_z(power, torch.tensor(model["row_stats"], dtype=torch.float32))
    if "db_per_unit" not in model:
        raise ValueError("detect's truck_classifier (config.json) has no db_per_unit: it was "
                         "fitted by an older `detect`; rerun `pipeline run --until detect`")
    rows_db = extent.db_rows(model["row_stats"], model["db_per_unit"])
    return extent.vehicle_logits(model, dets, z, axes, rows_db, elevation)


def choose(cfg, val_frames: list[dict], raw: list[list[dict]], truck_logits: list,
           trucks: dict | None, captions: CaptionsConfig) -> tuple[Rule, dict]:
    """The rule chosen on the val frames (`cfg`: the DetectPredictConfig; `raw`, `truck_logits`:
    `head_on_splits` of those frames; `trucks`: detect's classifier, None to keep the head's
    classes), and the val caption figures at it."""
    sizes = (trucks or {}).get("sizes")

    def threshold_on(dets):
        if cfg.score_threshold is None:
            return choose_threshold(val_frames, dets, captions, cfg.threshold_by)
        return cfg.score_threshold, caption_scores(val_frames, dets, cfg.score_threshold,
                                                   captions)

    def dets_at(truck_logit):
        return Rule(0.0, {}, truck_logit, cfg.nms_m, sizes,
                    cfg.nms_iou).detections(raw, truck_logits)

    threshold, val_caption = threshold_on(dets_at(None))
    truck_logit = None
    if trucks is not None:
        truck_logit, val_caption = choose_truck_logit(val_frames, dets_at, threshold, captions,
                                                      cfg.threshold_by, val_caption)
        if truck_logit is not None:
            threshold, val_caption = threshold_on(dets_at(truck_logit))
    own = {}
    if cfg.class_threshold_min_objects is not None:
        own, val_caption = choose_class_thresholds(val_frames, dets_at(truck_logit), captions,
                                                   threshold, cfg.class_threshold_min_objects,
                                                   cfg.threshold_by)
    return Rule(threshold, own, truck_logit, cfg.nms_m, sizes, cfg.nms_iou), val_caption


def usable_frames(inputs, splits: tuple[str, ...]) -> tuple[dict, dict, dict]:
    """(frame_id -> ingest record, for the frames of `splits`; split -> the ids with readable
    radar data in `project`; split -> the ids masked as unreadable, decision 0160)."""
    from stages.common.frames import read_frames
    from stages.detection.head import check_objects, radar_frame_ids
    from stages.training.data import bad_frames, usable

    frames = {r["frame_id"]: r for r in read_frames(inputs["ingest"]) if r["split"] in splits}
    check_objects(list(frames.values()))
    available = radar_frame_ids(inputs["project"])
    bad = bad_frames(inputs, "radar")
    ids, masked = {}, {}
    for s in splits:
        ids[s], masked[s] = usable([f for f, r in frames.items()
                                    if r["split"] == s and f in available], bad)
    if not ids.get("val"):
        raise ValueError("no val frames with radar data in the project artifact (the head's "
                         "caption threshold is chosen on val; check ingest.split)")
    return frames, ids, masked


def truck_classifier(detect, cfg) -> dict | None:
    """`detect`'s truck classifier, or None when `cfg.truck_by_extent` is off."""
    import json

    from stages.detection.head import CONFIG_FILE

    if not cfg.truck_by_extent:
        return None
    return json.loads(detect.file(CONFIG_FILE).read_text()).get("truck_classifier")


def choose_on_val(inputs, cfg, captions: CaptionsConfig) -> tuple[Rule, dict]:
    """`detect_predict`'s choice of the rule (`cfg`: its config), made on the same val frames
    by the same code, for a stage that reads the head but not `detect_predict` (whose key
    covers the test frames): Stage 2's head tokens (`finetune.head_tokens: written`)."""
    frames, ids, _ = usable_frames(inputs, ("val",))
    raw, logits, trucks = head_on_splits(inputs, cfg, {"val": ids["val"]})
    return choose(cfg, [frames[f] for f in ids["val"]], raw["val"], logits["val"], trucks,
                  captions)


def gt_objects(frames: list[dict], captions: CaptionsConfig) -> list:
    """The parsed objects of the frames' GT JSON captions, built from ingest's objects."""
    from stages.captioning import parse, render

    return [parse.parse(render.json_caption(*render.select(
        f["objects"], top_k=captions.top_k, max_range_m=captions.max_range_m,
        max_abs_azimuth_deg=captions.max_abs_azimuth_deg), with_count=captions.json_count),
        "json", captions.top_k).objects for f in frames]


def caption_scores(frames: list[dict], dets: list[list[dict]], threshold: float,
                   captions: CaptionsConfig, gt: list | None = None,
                   class_thresholds: dict[str, float] | None = None) -> dict:
    """Caption metrics (F1, range and azimuth MAE on matched objects, ...) of the head's
    captions at `threshold` (and `class_thresholds`) against the GT captions of the same
    frames (`gt`: their parsed objects, when already known)."""
    from stages.captioning import metrics, parse
    from stages.detection.head import caption_text

    gt = gt_objects(frames, captions) if gt is None else gt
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
    n_written = c["n_pred"] + c["n_gt"]
    return float(2 * c["near_n"] / n_written) if n_written else 0.0


def _gains(m: dict, best: dict, key: str) -> bool:
    """Whether the val figures `m` beat `best` strictly on `key` (a tie keeps the earlier
    choice: the lower threshold, the shared one, the head's own classes)."""
    return (m[key] or 0) > (best[key] or 0) + 1e-12


def choose_threshold(frames, dets, captions: CaptionsConfig,
                     by: str = "near_f1") -> tuple[float, dict]:
    """The confidence threshold with the best val `by` (near_f1 | caption_f1; ties: the
    lower threshold), and the val caption figures at it."""
    key = CRITERION[by]
    gt = gt_objects(frames, captions)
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
    gt = gt_objects(frames, captions)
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
    gt = gt_objects(frames, captions)
    best: tuple[float | None, dict] = (None, base)
    for t in extent.THRESHOLDS:
        m = caption_scores(frames, dets_at(t), threshold, captions, gt)
        if _gains(m, best[1], key):
            best = (t, m)
    return best
