"""How faithfully Stage 2 writes what its tokens state (`finetune.encoder: radar_detections`,
`head_tokens: written`; decision 0241).

With written tokens, token k states the k-th object of the head's own caption (decision 0236),
so a captioner that copied would score as the head does. This compares, frame by frame on a
split, the captioner's caption (`decode`) with the head's (`detect_predict`) and with the GT
(`captions`): object counts and classes kept, and the captioner's range / azimuth departure from
the head's statement on the pairs the caption metric forms (class-gated Hungarian), overall, on
the frames where the head itself is right (GT classes, every pair within 2 m and 2 deg), and by
the object's place in the caption.

Usage: python bench/copy_fidelity.py --store DIR [--split val] [-s key=value ...]
(the config's artifacts must be in the store: `pipeline run --until decode` with the same -s).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RIGHT_M, RIGHT_DEG = 2.0, 2.0   # "the head is right": every pair within these


def departures(reference, captions):
    """(range, azimuth) absolute differences of the caption metric's pairs, `reference` as GT."""
    from stages.captioning.metrics import matched_pairs

    pairs = matched_pairs(reference, captions)
    return pairs["range_err"], pairs["azimuth_err"]


def main() -> None:
    import numpy as np

    from pipeline.api import Pipeline
    from stages.captioning.parse import parse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--split", choices=("val", "test"), default="val")
    ap.add_argument("-s", dest="sets", action="append", default=[], help="config override")
    args = ap.parse_args()
    pipe = Pipeline(overrides=args.sets, store=args.store)
    fmt = pipe.loaded.config.captions.format
    head = {r["frame_id"]: r for r in pipe.read_jsonl("detect_predict", "predictions.jsonl")
            if r.get("split") == args.split}
    written = {r["frame_id"]: r["text"] for r in pipe.read_jsonl("decode", "predictions.jsonl")}
    gt = {r["frame_id"]: r[fmt] for r in pipe.read_jsonl("captions", "captions.jsonl")}
    ids = [f for f in head if f in written]
    objects = {name: [parse(texts[f], fmt).objects for f in ids]
               for name, texts in (("gt", gt), ("head", {f: head[f]["text"] for f in ids}),
                                   ("captioner", written))}
    g, h, c = objects["gt"], objects["head"], objects["captioner"]
    right = []
    for i in range(len(ids)):
        if g[i] and sorted(o.cls for o in g[i]) == sorted(o.cls for o in h[i]):
            dr, da = departures([g[i]], [h[i]])
            if (dr <= RIGHT_M).all() and (da <= RIGHT_DEG).all():
                right.append(i)
    print(f"{args.split}: {len(ids)} frames; objects written: head {sum(map(len, h))}, "
          f"captioner {sum(map(len, c))}; the head is right on {len(right)} frames")
    for name, sel in (("every frame", range(len(ids))), ("frames the head gets right", right)):
        sel = list(sel)
        pick = lambda rows: [rows[i] for i in sel]  # noqa: E731
        copy_r, copy_a = departures(pick(h), pick(c))
        head_r, head_a = departures(pick(g), pick(h))
        cap_r, cap_a = departures(pick(g), pick(c))
        same = np.mean([len(h[i]) == len(c[i]) for i in sel])
        same_cls = np.mean([sorted(o.cls for o in h[i]) == sorted(o.cls for o in c[i])
                            for i in sel])
        print(f"  {name}: same count {same:.3f}, same classes {same_cls:.3f}; captioner - head "
              f"range {np.nanmean(copy_r):.2f} m (median {np.nanmedian(copy_r):.1f}, exact "
              f"{np.mean(copy_r == 0):.3f}), azimuth {np.nanmean(copy_a):.2f} deg (median "
              f"{np.nanmedian(copy_a):.1f}); vs GT: head {np.nanmean(head_r):.2f} m / "
              f"{np.nanmean(head_a):.2f} deg, captioner {np.nanmean(cap_r):.2f} m / "
              f"{np.nanmean(cap_a):.2f} deg")
    for k in range(4):   # by place in the caption, on the frames the head gets right
        both = [i for i in right if len(h[i]) > k and len(c[i]) > k]
        if both:
            dr = np.array([abs(h[i][k].range_m - c[i][k].range_m) for i in both])
            da = np.array([abs(h[i][k].azimuth_deg - c[i][k].azimuth_deg) for i in both])
            print(f"  object {k + 1} of the caption ({len(both)} frames the head gets right): "
                  f"|captioner - head| range {dr.mean():.2f} m, azimuth {da.mean():.2f} deg")


if __name__ == "__main__":
    main()
