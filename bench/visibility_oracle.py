"""What the radar frames show of the caption objects, and what the head misses of them
(decisions 0221, 0224).

The *visibility oracle* writes each frame's caption from its GT objects whose 3 x 3 bins reach a
row z-score (the frame's power against the train rows' mean and sd: decision 0221's gate),
placed exactly, and scores it with the caption metric. Its range MAE is what a detector that
found every shown object, and nothing else, would score.

With `--head` (a `detect_predict` artifact directory: its boxes.jsonl and chosen threshold) it
also sorts the val GT caption objects by what the head did with them: found (a right-class
detection within the near-pair gate, above the threshold), right class below the threshold,
wrong class, or no detection near; with each group's median z, the rank of its peak among the
frame's 3 x 3 maxima and its range.

It reads the store's latest refs (ingest, project, align), as bench/detect.py and
bench/peak_recall.py do: after `pipeline table --run` those are the last variant's (66ch, say),
so run the default `pipeline run` last for the demo's figures.

Usage: python bench/visibility_oracle.py --store DIR [--head DIR] [--z 1 2 3]
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def peak_z(project, stats: dict, frame_ids: list[str], mean, sd):
    """(N, h, w) the frames' 3 x 3 maximum of row z, and (N, h, w) whether a bin is a maximum
    (`stats`: the radar standardisation, `radar_stats`)."""
    import torch

    from stages.detection.head import Memory, power_stats, radar_set
    from stages.nn.detr_head import frame_power

    spec = power_stats(stats)
    mem = Memory(radar_set(project.path, frame_ids, stats), None, "map", 64, False, "oracle",
                 "none")
    power = mem.radar_power(lambda x: frame_power(x, spec))
    z = ((power - mean[:, None]) / sd[:, None]).float()
    peak = torch.nn.functional.max_pool2d(z[:, None], 3, 1, 1)[:, 0]
    return peak, z == peak


def main() -> None:
    import numpy as np

    from artifacts.store import Store
    from schemas.captions import CaptionsConfig
    from stages.captioning import metrics, parse, render
    from stages.captioning.metrics import NEAR_AZIMUTH_DEG, NEAR_RANGE_M
    from stages.captioning.vocab import class_word
    from stages.common.frames import read_frames
    from stages.detection.rule import gt_objects as _gt_objects
    from stages.detection.head import (Memory, caption_text, power_stats, radar_axes,
                                       radar_frame_ids, radar_set, radar_stats)
    from stages.nn.detr_head import frame_power, row_stats

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--head", type=Path, default=None, help="a detect_predict artifact dir")
    ap.add_argument("--z", type=float, nargs="+", default=[1.0, 2.0, 3.0])
    args = ap.parse_args()
    store = Store(args.store)

    def latest(stage):
        return store.load(stage, json.loads((args.store / "refs" / f"{stage}.json")
                                            .read_text())["key"])

    ingest, project, align = latest("ingest"), latest("project"), latest("align")
    available = radar_frame_ids(project)
    records = [r for r in read_frames(ingest) if r["frame_id"] in available]
    stats = radar_stats(align.path)
    spec = power_stats(stats)
    train = Memory(radar_set(project.path, [r["frame_id"] for r in records
                                            if r["split"] == "train"], stats),
                   None, "map", 64, False, "train", "none")
    mean, sd = row_stats(train.radar_power(lambda x: frame_power(x, spec)))
    r_axis, a_axis = (np.asarray(a) for a in radar_axes(train.radar))
    captions = CaptionsConfig()

    def bin_of(range_m, azimuth_deg):
        return np.abs(r_axis - range_m).argmin(), np.abs(a_axis - azimuth_deg).argmin()

    for split in ("val", "test"):
        frames = [r for r in records if r["split"] == split]
        peak, _ = peak_z(project, stats, [r["frame_id"] for r in frames], mean, sd)
        gt = _gt_objects(frames, captions)
        weather = np.array([r["weather"] for r in frames])
        for zmin in args.z:
            pred = []
            for i, rec in enumerate(frames):
                shown = [{"class": o["class"], "score": 1.0, "range_m": o["range_m"],
                          "azimuth_deg": o["azimuth_deg"]} for o in rec["objects"]
                         if peak[i][bin_of(o["range_m"], o["azimuth_deg"])] >= zmin]
                pred.append(parse.parse(caption_text(shown, 0.5, captions), "json",
                                        captions.top_k).objects)
            counts = metrics.frame_stats(gt, pred)
            row = {"split": split, "z": zmin, "overall": metrics.summarise(counts),
                   "per_weather": metrics.by_group(counts, weather)}
            print(json.dumps({"oracle": row}))

    if args.head is None:
        return
    saved = json.loads((args.head / "config.json").read_text())
    threshold, own = saved["score_threshold"], saved.get("class_thresholds", {})
    boxes = {r["frame_id"]: r["boxes"] for r in
             map(json.loads, (args.head / "boxes.jsonl").read_text().splitlines())}
    frames = [r for r in records if r["split"] == "val" and r["frame_id"] in boxes]
    peak, is_max = peak_z(project, stats, [r["frame_id"] for r in frames], mean, sd)
    groups = defaultdict(list)
    for i, rec in enumerate(frames):
        maxima = np.sort(peak[i][is_max[i]].numpy())[::-1]
        _, objs = render.select(rec["objects"], top_k=captions.top_k,
                                max_range_m=captions.max_range_m,
                                max_abs_azimuth_deg=captions.max_abs_azimuth_deg)
        for o in objs:
            near = [b for b in boxes[rec["frame_id"]]
                    if abs(b["range_m"] - o.range_m) <= NEAR_RANGE_M
                    and abs(b["azimuth_deg"] - o.azimuth_deg) <= NEAR_AZIMUTH_DEG]
            same = [b for b in near if class_word(b["class"]) == o.cls]
            group = ("found" if any(b["score"] >= own.get(b["class"], threshold) for b in same) else
                     "right class, below threshold" if same else
                     "wrong class" if near else "no detection near")
            z = float(peak[i][bin_of(o.range_m, o.azimuth_deg)])
            groups[group].append((z, int((maxima > z + 1e-6).sum()) + 1, o.range_m))
    total = sum(len(v) for v in groups.values())
    for group, rows in groups.items():
        a = np.array(rows)
        print(json.dumps({"head_val": group, "share": round(len(a) / total, 3), "n": len(a),
                          "median_z": round(float(np.median(a[:, 0])), 2),
                          "share_below_z2": round(float(np.mean(a[:, 0] < 2)), 3),
                          "median_peak_rank": float(np.median(a[:, 1])),
                          "share_rank_over_24": round(float(np.mean(a[:, 1] > 24)), 3),
                          "median_range_m": round(float(np.median(a[:, 2])), 1)}))


if __name__ == "__main__":
    main()
