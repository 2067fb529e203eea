"""Are the caption objects visible in the radar frame, and which ones does the head find?
(decision 0219; val split only.)

1. Peak recall: the share of the val GT caption objects with one of a frame's N strongest 3 x 3
   local maxima of the power channel within the near gate (4 m, 8 deg), with the raw power and
   with each range row standardised by the train frames' row mean and sd (what
   `detect.proposals: peaks` ranks by), and from each frame's own row median
   (`detect.peak_floor: frame`, decision 0220), against N random positions; and each class's
   median row z-score at its object's bins.
2. One score scale for every weather: over all val 3 x 3 maxima, the ROC AUC of the z-score
   for "an object is within the gate" (pooled, and within each weather), and per weather the
   share of maxima above z = 3 that are near no object, for each floor.
3. What each weather leaves visible: per weather, over the train and the val frames (never
   test), the share of caption objects whose bins reach z > 3 (train floor), and that share
   among objects beyond 40 m, with the number of sequences.
4. With `--boxes`: per class, the share of val caption objects that the store's detect_predict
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


def _auc(score, label) -> float:
    """ROC AUC of `score` for the boolean `label` (rank statistic; nan without both kinds)."""
    from scipy.stats import rankdata

    n1, n0 = int(label.sum()), int((~label).sum())
    if not n1 or not n0:
        return float("nan")
    return float((rankdata(score)[label].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def main() -> None:
    import numpy as np
    import torch
    import torch.nn.functional as F

    from artifacts.store import Store
    from schemas.captions import CaptionsConfig
    from stages.captioning.vocab import class_word
    from stages.common.frames import read_frames
    from stages.common.jsonl import read_jsonl
    from stages.detection.rule import gt_objects as _gt_objects
    from stages.detection.head import (power_stats, radar_axes, radar_frame_ids, radar_set,
                                       radar_stats)
    from stages.nn.detr_head import _less_row_median, frame_power, row_stats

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
        x = torch.stack([radar[i] for i in range(len(radar))])
        return frame_power(x, power_stats(stats))[:, 0], radar_axes(radar)

    def object_z(z, o):    # the strongest z-score of the 3 x 3 bins at a caption object
        ri, ai = int(np.abs(rax - o.range_m).argmin()), int(np.abs(aax - o.azimuth_deg).argmin())
        return float(z[max(ri - 1, 0):ri + 2, max(ai - 1, 0):ai + 2].max())

    train, _ = power("train")
    val, (rax, aax) = power("val")
    mean, sd = row_stats(train)[:, :, None]          # the head's train floor (decision 0219)
    f_mean, f_sd = row_stats(_less_row_median(train))[:, :, None]
    def frame_offset(p):   # the frame's median residual from the train row means, one number
        return p - mean - (p - mean).flatten(1).median(dim=1).values[:, None, None]

    o_train = frame_offset(train)
    o_sd = o_train.std(dim=(0, 2))[:, None]
    scored = {"train floor": (val - mean) / sd,
              "frame floor": (_less_row_median(val) - f_mean) / f_sd,
              "frame offset": frame_offset(val) / o_sd}
    gt = _gt_objects(frames["val"], CaptionsConfig())
    n_obj = sum(len(g) for g in gt)
    print(f"val: {len(gt)} frames, {n_obj} caption objects")
    rows = {}
    for name, p in (("raw power", val), ("row-standardised (train)", scored["train floor"]),
                    ("row-standardised (frame)", scored["frame floor"])):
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
    weather = [f["weather"] for f in frames["val"]]
    for name, z in scored.items():
        q = z.unsqueeze(1)
        peak = (q == F.max_pool2d(q, 3, 1, 1)).squeeze(1).numpy()
        zs, hit, wx = [], [], []
        for i, g in enumerate(gt):
            ri, ai = np.nonzero(peak[i])
            r, a = rax[ri], aax[ai]
            near = np.zeros(len(ri), bool)
            for o in g:
                near |= (np.abs(r - o.range_m) <= GATE_M) & (np.abs(a - o.azimuth_deg) <= GATE_DEG)
            zs.append(z[i].numpy()[ri, ai])
            hit.append(near)
            wx += [weather[i]] * len(ri)
        zs, hit, wx = np.concatenate(zs), np.concatenate(hit), np.array(wx)
        line = [f"pooled AUC {_auc(zs, hit):.3f}"]
        for w in sorted(set(weather)):
            m = wx == w
            above = m & (zs > 3)
            line.append(f"{w} AUC {_auc(zs[m], hit[m]):.3f} noise share z>3 "
                        f"{(~hit[above]).mean() if above.any() else float('nan'):.2f}")
        print(f"{name:12s} " + "  ".join(line))
    gt_train = _gt_objects(frames["train"], CaptionsConfig())
    z_train = (train - mean) / sd
    visible = collections.defaultdict(lambda: collections.defaultdict(list))
    for split, fr, g_all, zz in (("train", frames["train"], gt_train, z_train),
                                 ("val", frames["val"], gt, scored["train floor"])):
        for i, (f, g) in enumerate(zip(fr, g_all)):
            for o in g:
                zmax = object_z(zz[i], o)
                visible[(f["weather"], split)]["all"].append(zmax > 3)
                if o.range_m > 40:
                    visible[(f["weather"], split)]["far"].append(zmax > 3)
                visible[(f["weather"], split)]["seqs"].append(f["seq"])
    print("objects at z > 3 (train floor), by weather and split:")
    for (w, split), v in sorted(visible.items()):
        far = v["far"]
        print(f"  {w:10s} {split:5s} {len(set(v['seqs'])):3d} seqs  n {len(v['all']):5d}  "
              f"visible {np.mean(v['all']):.2f}  beyond 40 m: n {len(far):4d} visible "
              f"{np.mean(far) if far else float('nan'):.2f}")
    z = scored["train floor"]
    by_class = collections.defaultdict(list)
    for i, g in enumerate(gt):
        for o in g:
            by_class[o.cls].append(object_z(z[i], o))
    for cls, v in sorted(by_class.items(), key=lambda kv: -len(kv[1])):
        v = np.array(v)
        print(f"{cls:18s} n {len(v):4d}  median z {np.median(v):5.2f}  z > 3: {(v > 3).mean():.2f}")

    if args.boxes:
        pred = load("detect_predict")
        t = pred.manifest["outputs"]["score_threshold"]
        own = pred.manifest["outputs"].get("class_thresholds", {})
        boxes = {r["frame_id"]: r["boxes"] for _, r in read_jsonl(pred.path / "boxes.jsonl")}
        counts = collections.defaultdict(collections.Counter)
        for f, g in zip(frames["val"], gt):
            for o in g:
                near = [d for d in boxes[f["frame_id"]]
                        if abs(d["range_m"] - o.range_m) <= GATE_M
                        and abs(d["azimuth_deg"] - o.azimuth_deg) <= GATE_DEG]
                above = [d for d in near if d["score"] >= own.get(d["class"], t)]
                kind = ("found" if any(class_word(d["class"]) == o.cls for d in above)
                        else "another class" if above
                        else "below threshold" if near else "no query near")
                counts[o.cls][kind] += 1
                counts["all"][kind] += 1
        print(f"the head's val boxes, threshold {t}"
              + (f", per class {own}" if own else "") + ":")
        for cls, c in counts.items():
            n = sum(c.values())
            print(f"{cls:18s} n {n:4d}  " + "  ".join(f"{k} {v / n:.2f}" for k, v in sorted(c.items())))


if __name__ == "__main__":
    main()
