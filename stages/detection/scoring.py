"""Scoring the detection head beside the captions (issue 13; called by the `score` stage).

The head's JSON captions get the caption metrics on the same frames as the captioner, with
paired bootstrap differences against the captioner and the prior (one resampling of frames,
stratified by sequence, for both sides). Its boxes get BEV AP (`stages.detection.metrics`).
Captions carry neither boxes nor confidences, so a captioner gets no AP: the report says so.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from stages.captioning import bootstrap, metrics, parse
from stages.captioning.metrics import NEAR_AZIMUTH_DEG, NEAR_RANGE_M
from stages.captioning.report import edge_note, paired_weather_table
from stages.captioning.table1 import fmt
from stages.common.jsonl import InputError, read_jsonl

BOXES_FILE = "boxes.jsonl"
PREDICTIONS_FILE = "predictions.jsonl"
_BOX_KEYS = ("class", "score", "x", "y", "l", "w", "heading_deg")


def read_boxes(path: Path, known: Mapping[str, object]) -> dict[str, list[dict]]:
    """frame_id -> detections; InputError names file:line for bad rows."""
    out: dict[str, list[dict]] = {}
    for lineno, row in read_jsonl(path, ("frame_id", "boxes")):
        fid = str(row["frame_id"])
        if fid not in known:
            raise InputError(f"{path}:{lineno}: frame_id {fid!r} is not in captions.jsonl")
        if fid in out:
            raise InputError(f"{path}:{lineno}: frame_id {fid!r} appears twice")
        if not isinstance(row["boxes"], list):
            raise InputError(f"{path}:{lineno}: 'boxes' must be a list")
        for j, b in enumerate(row["boxes"]):
            missing = [k for k in _BOX_KEYS if not isinstance(b, dict) or k not in b]
            if missing:
                raise InputError(f"{path}:{lineno}: boxes[{j}] lacks {', '.join(missing)}")
        out[fid] = row["boxes"]
    return out


def _stats(frames: Sequence[dict], texts: Sequence[str], fmt: str, top_k: int):
    gt = [parse.parse(f[fmt], fmt, top_k).objects for f in frames]
    parsed = [parse.parse(t, fmt, top_k) for t in texts]
    failed = [p.status == parse.FAILED for p in parsed]
    objs = [p.objects if not f else [] for p, f in zip(parsed, failed)]
    return metrics.frame_stats(gt, objs, failed), parsed


def counting(frames: Sequence[dict], parsed: Sequence, top_k: int) -> dict:
    """Object-count RMSE (the caption's stated count, else its list length) and bus/truck
    presence accuracy (a truck among the listed objects) against the GT captions: what the
    linear probes measure on the encoder, measured on a model's output."""
    n = np.array([f["n_objects"] for f in frames], float)
    said = np.array([p.count if p.count is not None else len(p.objects) for p in parsed], float)
    truck_gt = np.array([any(o["class"] == "truck" for o in f["objects"]) for f in frames])
    truck = np.array([any(o.cls == "truck" for o in p.objects) for p in parsed])
    return {"count_rmse": float(np.sqrt(np.mean((said - n) ** 2))) if len(n) else None,
            "bus_truck_acc": float(np.mean(truck == truck_gt)) if len(n) else None}


def score_head(detect_dir: Path, probes: Mapping[str, object], captions: list[dict],
               frames: list[dict], objects: dict, model_texts: Sequence[str] | None,
               model_fmt: str, prior_text_json: str, top_k: int, n_boot: int, seed: int,
               level: float) -> tuple[dict, np.ndarray]:
    """scores.json's `head` section for the frames `frames` (captions.jsonl rows, the frames the
    captioner was scored on), and the head's per-frame STATS rows on them (`pipeline compare`
    pairs two heads by them); `objects` = frame_id -> ingest's GT objects (boxes)."""
    from stages.detection import metrics as det_metrics

    by_id = {c["frame_id"]: c for c in captions}
    preds_path = Path(detect_dir) / PREDICTIONS_FILE
    texts: dict[str, str] = {}
    for lineno, row in read_jsonl(preds_path, ("frame_id", "text")):
        if str(row["frame_id"]) not in by_id:
            raise InputError(f"{preds_path}:{lineno}: frame_id {row['frame_id']!r} is not in "
                             "captions.jsonl")
        texts[str(row["frame_id"])] = row["text"]
    boxes = read_boxes(Path(detect_dir) / BOXES_FILE, by_id)
    missing = [f["frame_id"] for f in frames if f["frame_id"] not in texts
               or f["frame_id"] not in boxes]
    if missing:
        raise InputError(f"{preds_path}: no head prediction for {len(missing)} scored "
                         f"frame(s), e.g. {missing[0]!r}")
    weather, seq = [f["weather"] for f in frames], [f["seq"] for f in frames]
    head_stats, head_parsed = _stats(frames, [texts[f["frame_id"]] for f in frames], "json",
                                     top_k)
    prior_stats, _ = _stats(frames, [prior_text_json] * len(frames), "json", top_k)
    out = {"format": "json", **metrics.score_frames(head_stats, weather, seq),
           "counting": counting(frames, head_parsed, top_k), "encoder_probes": dict(probes)}
    if model_texts is not None:
        model_stats, model_parsed = _stats(frames, model_texts, model_fmt, top_k)
        out["model_counting"] = counting(frames, model_parsed, top_k)
    if n_boot:
        # One resampling of [head, prior, captioner] serves the head's CIs and every paired
        # difference: the draws each would make alone with this seed.
        w = head_stats.shape[1]
        parts = [head_stats, prior_stats] + ([model_stats] if model_texts is not None else [])
        every = bootstrap.sequence_replicates(np.concatenate(parts, axis=1), weather, seq,
                                              n_boot, seed)
        out["ci"] = {"level": level, **bootstrap.bootstrap_all(
            head_stats, weather, seq, n_boot, seed, level,
            replicates=bootstrap.columns(every, np.r_[0:w]))}
        out["vs_prior"] = bootstrap.paired_difference(
            head_stats, prior_stats, weather, seq, n_boot, seed, level,
            replicates=bootstrap.columns(every, np.r_[0:2 * w]))
        if model_texts is not None:
            # the tokenisation question: F1 and range / azimuth error, head − captioner
            paired = bootstrap.paired_differences(
                head_stats, model_stats, weather, seq, n_boot, seed, level,
                ("f1", "range_mae", "azimuth_mae"),
                replicates=bootstrap.columns(every, np.r_[0:w, 2 * w:3 * w]))
            out["vs_model"] = paired.pop("f1")
            out["vs_model_mae"] = paired
    out["bev_ap"] = det_metrics.evaluate(
        [objects[f["frame_id"]] for f in frames], [boxes[f["frame_id"]] for f in frames],
        weather, seq, n_boot=min(n_boot, 500), seed=seed, level=level)
    return out, head_stats


def _f(v, digits=3) -> str:
    return fmt(v, digits)


def report_section(head: dict, sequences: Mapping[str, int] | None = None) -> str:
    """Markdown for report.md: the head's caption metrics, paired differences (overall and per
    weather; `sequences`: each weather's sequence count) and BEV AP."""
    o = head["overall"]
    lines = ["", "## Detection head (`detect`)", "",
             f"The set-prediction head's JSON captions on the same {o['n_frames']} frames: "
             f"F1 {_f(o['f1'])}, precision {_f(o['precision'])}, recall {_f(o['recall'])}, "
             f"range MAE {_f(o['range_mae'], 2)} m and azimuth MAE {_f(o['azimuth_mae'], 2)}° "
             f"on matched objects, hallucination {_f(o['hallucination'])}; count RMSE "
             f"{_f(head['counting']['count_rmse'], 2)}. On the near pairs (the same object: "
             f"within {NEAR_RANGE_M:g} m and {NEAR_AZIMUTH_DEG:g}°; {_f(o.get('near_share'))} "
             f"of the matched pairs) range MAE {_f(o.get('near_range_mae'), 2)} m, azimuth MAE "
             f"{_f(o.get('near_azimuth_mae'), 2)}°: the rest of the matched-object error is "
             "missed or spurious objects paired with another of their class.", ""]
    diffs = [("F1", "the captioner", head.get("vs_model")),
             ("F1", "the prior", head.get("vs_prior")),
             *((label, "the captioner", (head.get("vs_model_mae") or {}).get(m))
               for label, m in (("range MAE (m)", "range_mae"),
                                ("azimuth MAE (°)", "azimuth_mae")))]
    for label, name, d in diffs:
        if d and d.get("diff") is not None:
            lines.append(f"* {label} head − {name}: {_f(d['diff'])} "
                         f"(paired {int(d['level'] * 100)} % CI {_f(d['ci'][0])} to "
                         f"{_f(d['ci'][1])}; P(head higher) {_f(d['p_better'], 2)})"
                         f"{edge_note(d)}")
    model_mae = head.get("vs_model_mae") or {}
    table = paired_weather_table(
        [("F1 − prior", head.get("vs_prior"), True, 3),
         ("F1 − captioner", head.get("vs_model"), True, 3),
         ("Range MAE − captioner (m)", model_mae.get("range_mae"), False, 2),
         ("Azimuth MAE − captioner (°)", model_mae.get("azimuth_mae"), False, 2)],
        sequences or {})
    if table:
        lines += ["", "Per weather, the head − the prior and − the captioner (paired CIs over the "
                  "weather's sequences):", "", *table]
    ap = head["bev_ap"]
    names = [k for k in ap["overall"]]
    lines += ["", f"BEV AP (R{ap['recall_points']}, rotated boxes) over {ap['region']['name']}; "
              "'Total' pools every scored frame, as K-RADAR reports it. Captions carry no boxes "
              "or confidences, so the captioner and the prior get caption metrics only, never "
              "an AP.", "",
              "| | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|",
              "| Total | " + " | ".join(_f(ap["overall"][k]) for k in names) + " |"]
    for w, block in ap["per_weather"].items():
        lines.append(f"| {w} | " + " | ".join(_f(block.get(k)) for k in names) + " |")
    lines += ["", f"GT boxes in the region: {ap['n_gt']}.", ""]
    return "\n".join(lines)
