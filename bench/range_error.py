"""Where a model's range MAE comes from (decision 0243): the caption metric's pairs split into
near ones (the same object: within 4 m and 8 deg, decision 0212) and wrong-object ones (a missed
object paired with a spurious one of its class), each sequence's share of the error, the MAE
without the worst sequences, and what the model writes for the near trucks (GT Bus or Truck
under `--near-truck-m`).

It reads what is scored and chooses nothing; a test split's figures it prints are for reporting.

Usage: python bench/range_error.py --store DIR [--split val] [--model head|captioner]
       [-s key=value ...]   (the config's artifacts must be in the store)
"""
from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def near_truck_fates(gt, pred, near_m: float, gate_m: float, gate_deg: float) -> Counter:
    """For each GT truck closer than `near_m`: the sorted classes the model writes within the
    gate of it ('missed' when none)."""
    fates = Counter()
    for g_objs, p_objs in zip(gt, pred):
        for o in g_objs:
            if o.cls != "truck" or o.range_m is None or o.range_m >= near_m:
                continue
            near = [q.cls for q in p_objs if q.range_m is not None and q.azimuth_deg is not None
                    and abs(q.range_m - o.range_m) <= gate_m
                    and abs(q.azimuth_deg - o.azimuth_deg) <= gate_deg]
            fates["+".join(sorted(near)) or "missed"] += 1
    return fates


def near_truck_offsets(gt, pred, near_m: float, window_m: float = 12.0,
                       window_deg: float = 15.0) -> dict:
    """For each GT truck closer than `near_m`, the written object nearest to it in range within
    `window_m` and `window_deg` (any class): per class written, how many and their mean signed
    range and azimuth offset (written − GT). A truck's return comes from its near face, half a
    truck length before the centre its GT range names; a head that places the face writes a
    negative range offset."""
    out: dict[str, list] = {}
    for g_objs, p_objs in zip(gt, pred):
        for o in g_objs:
            if o.cls != "truck" or o.range_m is None or o.range_m >= near_m:
                continue
            cands = [q for q in p_objs if q.range_m is not None and q.azimuth_deg is not None
                     and abs(q.range_m - o.range_m) <= window_m
                     and abs(q.azimuth_deg - o.azimuth_deg) <= window_deg]
            if not cands:
                out.setdefault("none", []).append((0.0, 0.0))
                continue
            q = min(cands, key=lambda q: abs(q.range_m - o.range_m))
            out.setdefault(q.cls, []).append((q.range_m - o.range_m,
                                              q.azimuth_deg - o.azimuth_deg))
    return {c: {"n": len(v), "range_offset_m": round(sum(d for d, _ in v) / len(v), 2),
                "azimuth_offset_deg": round(sum(a for _, a in v) / len(v), 2)}
            for c, v in sorted(out.items())}


def main() -> None:
    import numpy as np

    from pipeline.api import Pipeline
    from stages.captioning.metrics import NEAR_AZIMUTH_DEG, NEAR_RANGE_M, matched_pairs
    from stages.captioning.parse import parse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--split", choices=("val", "test"), default="val")
    ap.add_argument("--model", choices=("head", "captioner"), default="head")
    ap.add_argument("--near-truck-m", type=float, default=25.0)
    ap.add_argument("--worst", type=int, default=3, help="sequences to leave out, one by one")
    ap.add_argument("-s", dest="sets", action="append", default=[], help="config override")
    args = ap.parse_args()
    pipe = Pipeline(overrides=args.sets, store=args.store)
    fmt = pipe.loaded.config.captions.format
    stage = "detect_predict" if args.model == "head" else "decode"
    texts = {r["frame_id"]: r["text"] for r in pipe.read_jsonl(stage, "predictions.jsonl")}
    gt = {r["frame_id"]: r for r in pipe.read_jsonl("captions", "captions.jsonl")
          if r["split"] == args.split and r["frame_id"] in texts}
    ids = sorted(gt)
    g = [parse(gt[f][fmt], fmt).objects for f in ids]
    p = [parse(texts[f], fmt).objects for f in ids]
    pairs = matched_pairs(g, p)
    dr = pairs["range_err"]
    seq = np.array([str(gt[ids[i]]["seq"]) for i in pairs["frame"]])
    weather = {str(gt[f]["seq"]): gt[f]["weather"] for f in ids}
    ok = np.isfinite(dr)
    near = ok & pairs["near"]
    total = dr[ok].sum()
    print(f"{args.model}, {args.split}: {len(ids)} frames, {ok.sum()} pairs with a range, "
          f"range MAE {dr[ok].mean():.2f} m")
    wrong = ok & ~near
    print(f"  near pairs {near.sum()} ({near.sum() / ok.sum():.3f}), range MAE "
          f"{dr[near].mean():.2f} m; wrong-object pairs {wrong.sum()}, carrying "
          f"{dr[wrong].sum() / total:.2f} of the range error, {dr[wrong].mean():.1f} m each")
    shares = sorted(((dr[ok & (seq == s)].sum() / total, s) for s in set(seq[ok])), reverse=True)
    print("  sequence  weather     pairs  range MAE  share of the error")
    for share, s in shares[:max(args.worst, 5)]:
        m = ok & (seq == s)
        print(f"  {s:>8}  {weather[s]:<10} {m.sum():>6}  {dr[m].mean():>7.2f} m  {share:>8.2f}")
    left = ok.copy()
    for _, s in shares[:args.worst]:
        left &= seq != s
        print(f"  without the worst up to {s}: range MAE {dr[left].mean():.2f} m")
    fates = near_truck_fates(g, p, args.near_truck_m, NEAR_RANGE_M, NEAR_AZIMUTH_DEG)
    print(f"  GT trucks under {args.near_truck_m:g} m: {sum(fates.values())}; written within the "
          f"near gate as: {dict(fates.most_common())}")
    print(f"  the nearest written object to each (any class, within 12 m and 15 deg): "
          f"{near_truck_offsets(g, p, args.near_truck_m)}")


if __name__ == "__main__":
    main()
