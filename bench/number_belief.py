"""Does the captioner *know* where an object is? Its distribution over each number, read out
(decision 0217).

Greedy captions can write azimuth 0 for every object (decision 0214) either because the model
is unsure (a broad belief whose first digit is most often "0") or because its belief does not
depend on the radar at all. This separates the two. For the val frames whose GT caption and
greedy caption both hold exactly one object, it scores every integer azimuth and range after
the greedy prefix (stages/vlm/numbers.py, the prefix's KV cache shared) and prints one JSON
line per field:

  corr_with_gt       correlation of the belief's mean with the GT value over frames
  belief_mean_sd     spread of the belief's mean across frames (0: the same belief every frame)
  belief_sd          mean width (sd) of a frame's belief
  mae_greedy / mae_median / mae_belief_mean / mae_constant
                     absolute error of what greedy wrote, the belief's median, its mean, and of
                     the val GT's own median written for every frame

Only the val split; the config's decode artifact must be in the store (`pipeline run --until
decode`). Usage: python bench/number_belief.py --store DIR [-s key=value ...]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("-s", dest="sets", action="append", default=[], help="config override")
    args = ap.parse_args()

    import numpy as np
    import torch

    from pipeline.api import Pipeline
    from stages.decode import load_model, project
    from stages.vlm.data import caption_format, read_captions, split
    from stages.vlm.numbers import FIELD, candidates, median, number_logp

    pipe = Pipeline(overrides=args.sets, store=args.store)
    if not pipe.store.has("decode", pipe.key("decode")):
        raise SystemExit(f"no decode artifact for this config in {args.store}: run "
                         f"`{pipe.command('run', '--until', 'decode')}` first")
    inputs = pipe.stage_inputs("decode")
    caps = inputs["captions"]
    fmt = caption_format(caps)
    if fmt != "json":
        raise SystemExit(f"number_belief reads JSON captions; the config's format is {fmt}")
    records = {r["frame_id"]: r for r in split(read_captions(caps.file("captions.jsonl"), fmt),
                                                "val")}
    dec = pipe.store.load("decode", pipe.plans["decode"].key)
    greedy = {}
    for line in dec.file("predictions.jsonl").read_text().splitlines():
        row = json.loads(line)
        if row["frame_id"] in records:
            greedy[row["frame_id"]] = row["text"]
    picked = [f for f, t in greedy.items()
              if len(records[f]["objects"]) == 1 and len(FIELD.findall(t)) == 2]
    if not picked:
        raise SystemExit("no val frame has one GT object and one captioned object")
    with tempfile.TemporaryDirectory() as scratch:
        captioner, tok, *_, features = load_model(inputs, pipe.loaded.config.vlm, picked,
                                                  Path(scratch))
    tokens = project(captioner, features, 64)
    values = candidates(caps.outputs["max_abs_azimuth_deg"], caps.outputs["max_range_m"])
    rows = {f: [] for f in values}
    for row, fid in enumerate(picked):
        text = greedy[fid]
        for m in FIELD.finditer(text):
            field = m.group(1)
            logp = number_logp(captioner, tok, tokens, [(row, text[:m.start() + len(field) + 1])],
                               values[field])[0]
            p = (logp - logp.max()).exp()
            p = p / p.sum()
            v = torch.tensor(values[field], dtype=torch.float64)
            mean = float((p * v).sum())
            sd = float((p * (v - mean) ** 2).sum().sqrt())
            rows[field].append((records[fid]["objects"][0][field], int(m.group(2)), mean, sd,
                                median(values[field], logp)))
    for field, r in rows.items():
        gt, written, mean, sd, med = (np.array(c, dtype=float) for c in zip(*r))
        corr = float(np.corrcoef(gt, mean)[0, 1]) if mean.std() > 0 and gt.std() > 0 else None
        print(json.dumps({
            "field": field, "frames": len(gt), "corr_with_gt": corr,
            "belief_mean_sd": float(mean.std()), "belief_sd": float(sd.mean()),
            "gt_sd": float(gt.std()),
            "mae_greedy": float(np.abs(gt - written).mean()),
            "mae_median": float(np.abs(gt - med).mean()),
            "mae_belief_mean": float(np.abs(gt - mean).mean()),
            "mae_constant": float(np.abs(gt - np.median(gt)).mean())}))


if __name__ == "__main__":
    main()
