"""What Stage 2's written head tokens state as each class, against the GT caption objects
(decision 0236).

    python bench/head_token_classes.py --store .pipeline [--split train] [-s KEY=VALUE ...]

For every frame of the split it builds the tokens `finetune.head_tokens: written` trains on (the
rule chosen on val, as `finetune` chooses it) and counts, per written class, how many of its
tokens lie within the near gate (4 m, 8 deg; decision 0212) of a GT caption object of the same
class, of only another class, or of none. Needs a store where `detect` has run.
"""
from __future__ import annotations

import argparse
import json
from collections import Counter


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--split", default="train", choices=("train", "val", "test"))
    ap.add_argument("-s", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()

    from pipeline.api import Pipeline
    from stages.captioning.metrics import NEAR_AZIMUTH_DEG, NEAR_RANGE_M
    from stages.captioning.vocab import class_word
    from stages.detection.head import CLASSES, SCALES
    from stages.detection.rule import choose_on_val
    from stages.detection.tokens import detection_tokens
    from stages.vlm.features import encode

    pipe = Pipeline(overrides=args.sets, store=args.store)
    cfg = pipe.loaded.config
    inputs = pipe.stage_inputs("finetune")
    rule, _ = choose_on_val(inputs, cfg.detect_predict, cfg.captions)
    caps = [json.loads(line) for line in open(inputs["captions"].file("captions.jsonl"))]
    rows = [c for c in caps if c["split"] == args.split]
    fov = (cfg.captions.max_range_m, cfg.captions.max_abs_azimuth_deg)
    module, frames = detection_tokens(inputs["detect"], inputs["align"], inputs["project"].path,
                                      [c["frame_id"] for c in rows],
                                      cfg.finetune.detection_tokens, rule, fov)
    tokens = encode(module, frames, f"{args.split} tokens")
    k = len(CLASSES)
    counts: dict[str, Counter] = {}
    for row, frame_tokens in zip(rows, tokens):
        gt = json.loads(row["json"])["objects"]
        for t in frame_tokens[frame_tokens.abs().sum(-1) > 0]:
            word = class_word(CLASSES[int(t[:k].argmax())])
            r, a = float(t[k + 1]) * SCALES["range_m"], float(t[k + 2]) * SCALES["azimuth_deg"]
            near = {o["class"] for o in gt if abs(o["range_m"] - r) <= NEAR_RANGE_M
                    and abs(o["azimuth_deg"] - a) <= NEAR_AZIMUTH_DEG}
            counts.setdefault(word, Counter())[
                "same class" if word in near else "other class only" if near else "none"] += 1
    gt_counts = Counter(o["class"] for c in rows for o in json.loads(c["json"])["objects"])
    print(json.dumps({"split": args.split, "rule": rule.to_json(),
                      "written": {w: dict(c) for w, c in counts.items()},
                      "gt_caption_objects": dict(gt_counts)}, indent=1))


if __name__ == "__main__":
    main()
