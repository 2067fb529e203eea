"""Benchmark: parse and score N synthetic frames (default 10,000) as the score stage does.

Times `stages.score.score_texts` (GT parsing, prediction parsing, matching, overall /
per-weather / per-sequence metrics, the prior baseline, bootstrap CIs at `score.bootstrap`'s
default replicates and the paired ones against the prior); file I/O and figures are not included. Target: ≤ 5 s for 10,000 frames on one CPU core.

    python bench/score.py [--frames 10000] [--format json|prose] [--bootstrap 4000]
"""
from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from schemas.captions import CaptionsConfig  # noqa: E402
from schemas.score import ScoreConfig  # noqa: E402
from stages import captions  # noqa: E402
from stages.captioning.vocab import CLASS_WORDS  # noqa: E402
from stages.score import score_texts  # noqa: E402

WEATHER = {18: "normal", 38: "fog", 42: "light_snow", 46: "heavy_snow"}


def synthetic(n: int, seed: int = 0):
    """Caption rows for n frames over 4 test sequences, and model-like noisy predictions."""
    rnd = random.Random(seed)
    cfg, classes = CaptionsConfig(), sorted(CLASS_WORDS)
    rows = []
    for i in range(n):
        seq = list(WEATHER)[i * len(WEATHER) // n]
        objs = [{"class": rnd.choice(classes), "range_m": rnd.uniform(2, 90),
                 "azimuth_deg": rnd.uniform(-60, 60)} for _ in range(rnd.randint(0, 8))]
        rows.append(captions.caption_frame({"frame_id": f"{seq}/{i:05d}", "seq": seq,
                                            "split": "test", "weather": WEATHER[seq],
                                            "objects": objs}, cfg))
    return rows, rnd


def predictions(rows, fmt: str, rnd: random.Random) -> list[str]:
    """A model that is mostly right: jittered objects, dropped ones, 5% truncated outputs."""
    out = []
    for r in rows:
        objs = [{"class": next(k for k, v in CLASS_WORDS.items() if v == o["class"]),
                 "range_m": max(0.0, o["range_m"] + rnd.gauss(0, 4)),
                 "azimuth_deg": o["azimuth_deg"] + rnd.gauss(0, 6)}
                for o in r["objects"] if rnd.random() > 0.2]
        text = captions.caption_frame({**r, "objects": objs}, CaptionsConfig())[fmt]
        out.append(text[: len(text) // 2] if rnd.random() < 0.05 else text)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--format", choices=("json", "prose"), default="json")
    ap.add_argument("--bootstrap", type=int, default=ScoreConfig().bootstrap)
    args = ap.parse_args()
    rows, rnd = synthetic(args.frames)
    texts = predictions(rows, args.format, rnd)
    cfg = ScoreConfig(bootstrap=args.bootstrap)
    t0 = time.perf_counter()
    scores, *_ = score_texts(rows, texts, args.format, 4, texts[0], cfg)
    seconds = time.perf_counter() - t0
    o = scores["overall"]
    print(f"scored {args.frames} frames ({args.format}, {args.bootstrap} bootstrap replicates) "
          f"in {seconds:.2f} s  [target ≤ 5 s]  f1={o['f1']:.3f} "
          f"range_mae={o['range_mae']:.2f} parse_failure_rate={o['parse_failure_rate']:.3f}")


if __name__ == "__main__":
    main()
