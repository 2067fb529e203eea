"""Are the caption objects visible in the radar frame, and which ones does the head find?
(decision 0219; val split only.)

1. Peak recall: the share of the val GT caption objects with one of a frame's N strongest 3 x 3
   local maxima of the power channel within the near gate (4 m, 8 deg), with the raw power and
   with each range row standardised by the train frames' row mean and sd (what
   `detect.proposals: peaks` ranks by), against N random positions; and each class's median
   row z-score at its object's bins.
2. With `--boxes`: per class, the share of val caption objects that the store's detect_predict
   boxes find (a same-class detection at or above its threshold within the gate), find with
   another class, hold only below the threshold, or have no query near.

Usage: python bench/peak_recall.py --store DIR [--boxes]   (a store after `pipeline run
--until align`; --boxes also needs detect_predict: `-s detect.enabled=true --until score`)
"""
from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

GATE_M, GATE_DEG = 4.0, 8.0


def _near(o, r, a):
    import numpy as np

    return bool(np.any((np.abs(r - o.range_m) <= GATE_M) & (np.abs(a - o.azimuth_deg) <= GATE_DEG)))


def main() -> None:
    import numpy as np
    import torch
    import torch.nn.functional as F

    from artifacts.store import Store
    from schemas.captions import CaptionsConfig
    from stages.captioning.vocab import class_word
    from stages.common.frames import read_frames
    from stages.common.jsonl import read_jsonl
    from stages.detect_predict import _gt_objects
    from stages.detection.head import radar_axes, radar_frame_ids, radar_set, radar_stats

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--boxes", action="store_true", help="also the head's per-class finds")
    args = ap.parse_args()
    store = Store(args.store)

    def load(stage):
        return store.load(stage, json.loads((args.store / "refs" / f"{stage}.json").read_text())
                          ["key"])

    ingest, project, align = load("ingest"), load("project"), load("align")
    available = radar_frame_ids(project)
    frames = {s: [f for f in read_frames(ingest) if f["split"] == s and f["frame_id"] in available]
              for s in ("train", "val")}
    stats = radar_stats(align.path)

    def power(split):
        radar = radar_set(project.path, [f["frame_id"] for f in frames[split]], stats)
        return torch.stack([radar[i][0] for i in range(len(radar))]), radar_axes(radar)

    train, _ = power("train")
    val, (rax, aax) = power("val")
    mean, sd = train.mean(dim=(0, 2))[:, None], train.std(dim=(0, 2))[:, None]
    gt = _gt_objects(frames["val"], CaptionsConfig())
    n_obj = sum(len(g) for g in gt)
    print(f"val: {len(gt)} frames, {n_obj} caption objects")
    rows = {}
    for name, p in (("raw power", val), ("row-standardised power", (val - mean) / sd)):
        q = p.unsqueeze(1)
        peak = (q == F.max_pool2d(q, 3, 1, 1)).squeeze(1)
        ranked = torch.where(peak, p, torch.full_like(p, -1e9)).flatten(1)
        for n in (8, 16, 24, 48):
            top = ranked.topk(n, dim=1).indices.numpy()
            r, a = rax[top // p.shape[2]], aax[top % p.shape[2]]
            rows.setdefault(name, {})[n] = sum(_near(o, r[i], a[i]) for i, g in enumerate(gt)
                                               for o in g) / max(1, n_obj)
    rng = np.random.default_rng(0)
    for n in (8, 16, 24, 48):
        rows.setdefault("random positions", {})[n] = sum(
            _near(o, rng.uniform(rax.min(), rax.max(), n), rng.uniform(aax.min(), aax.max(), n))
            for g in gt for o in g) / max(1, n_obj)
    for name, by_n in rows.items():
        print(f"{name:24s} " + "  ".join(f"top-{n} {v:.3f}" for n, v in by_n.items()))
    z = (val - mean) / sd
    by_class = collections.defaultdict(list)
    for i, g in enumerate(gt):
        for o in g:
            ri, ai = int(np.abs(rax - o.range_m).argmin()), int(np.abs(aax - o.azimuth_deg).argmin())
            by_class[o.cls].append(float(z[i, max(ri - 1, 0):ri + 2, max(ai - 1, 0):ai + 2].max()))
    for cls, v in sorted(by_class.items(), key=lambda kv: -len(kv[1])):
        v = np.array(v)
        print(f"{cls:18s} n {len(v):4d}  median z {np.median(v):5.2f}  z > 3: {(v > 3).mean():.2f}")

    if args.boxes:
        pred = load("detect_predict")
        t = pred.manifest["outputs"]["score_threshold"]
        boxes = {r["frame_id"]: r["boxes"] for _, r in read_jsonl(pred.path / "boxes.jsonl")}
        counts = collections.defaultdict(collections.Counter)
        for f, g in zip(frames["val"], gt):
            for o in g:
                near = [d for d in boxes[f["frame_id"]]
                        if abs(d["range_m"] - o.range_m) <= GATE_M
                        and abs(d["azimuth_deg"] - o.azimuth_deg) <= GATE_DEG]
                kind = ("found" if any(class_word(d["class"]) == o.cls and d["score"] >= t
                                       for d in near)
                        else "another class" if any(d["score"] >= t for d in near)
                        else "below threshold" if near else "no query near")
                counts[o.cls][kind] += 1
                counts["all"][kind] += 1
        print(f"the head's val boxes, threshold {t}:")
        for cls, c in counts.items():
            n = sum(c.values())
            print(f"{cls:18s} n {n:4d}  " + "  ".join(f"{k} {v / n:.2f}" for k, v in sorted(c.items())))


if __name__ == "__main__":
    main()
