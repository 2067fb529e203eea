"""Do the issue targets hold on other training seeds? One row per seed of a configuration's
scored figures: the captioner against the prior (issue 12: F1, range and azimuth overall and on
the held-out weathers, the zero-input drop) and the head (issue 13: F1, range and azimuth MAE,
head − prior and head − captioner). Each CI cell says whether it excludes 0 on the better side,
holds 0 or is worse, and whether it sits at the edge of its Monte-Carlo error (decision 0248).

Training-seed noise is outside every CI `score` prints: a CI resamples the frames and sequences
of one trained model. This reads what is scored and chooses nothing; run it on val
(`-s score.split=val`) to decide, on test only to report.

Usage: python bench/seed_report.py --store DIR [--seeds align.seed,detect.seed,finetune.seed=0,1,2]
       [-s key=value ...] [--run]   (--run computes a missing seed through `score` first)
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

HELD_OUT = ("fog", "lightsnow")


def cell(diff: dict | None, higher_better: bool, digits: int) -> str:
    """report.md's cell: the difference, its CI, better / worse / holds 0, and the edge."""
    from stages.captioning.report import paired_cell

    return paired_cell(diff or {}, higher_better, digits)


def rows(scores: dict) -> dict[str, str]:
    """The figures of one seed's scores.json, by column name."""
    out = {"F1": f"{scores['overall']['f1']:.3f}",
           "F1 − prior": cell(scores.get("vs_prior"), True, 3)}
    mae = scores.get("vs_prior_mae") or {}
    for m, name in (("range_mae", "range"), ("azimuth_mae", "azimuth")):
        out[f"{name} − prior"] = cell(mae.get(m), False, 1)
        for w in HELD_OUT:
            out[f"{w} {name} − prior"] = cell((mae.get(m) or {}).get("per_weather", {}).get(w),
                                              False, 1)
    swap = scores.get("swap_test") or {}
    out["zero-input drop"] = cell(swap.get("f1_drop_zeros"), True, 3)
    head = scores.get("head")
    if head:
        o = head["overall"]
        out["head F1"] = f"{o['f1']:.3f}"
        out["head range MAE (m)"] = f"{o['range_mae']:.2f}"
        out["head azimuth MAE (°)"] = f"{o['azimuth_mae']:.2f}"
        out["head − prior"] = cell(head.get("vs_prior"), True, 3)
        out["head − captioner"] = cell(head.get("vs_model"), True, 3)
    return out


def main() -> None:
    from artifacts.store import Store
    from pipeline.compare import Seeds, expand
    from pipeline.table import TableRequest, Variant, collect

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True, type=Path)
    ap.add_argument("--seeds", default="align.seed,detect.seed,finetune.seed=0,1,2")
    ap.add_argument("-s", dest="sets", action="append", default=[], help="config override")
    ap.add_argument("--run", action="store_true", help="compute a missing seed first")
    args = ap.parse_args()
    seeds = Seeds.parse(args.seeds)
    req = TableRequest(sets=args.sets, store=Store(args.store),
                       echo=lambda line: print(line, file=sys.stderr, flush=True))
    results = [collect(req, rnd, run=args.run)[0]
               for rnd in expand([Variant("seed", ())], seeds)]
    missing = [r for r in results if r.scores is None]
    for r in missing:
        print(f"{r.variant.name}: {r.error or 'missing'}: {req.run_command(r.variant)}",
              file=sys.stderr)
    table = [(r.variant.name.partition("@")[2], rows(r.scores)) for r in results if r.scores]
    if not table:
        sys.exit(1)
    split = results[0].scores.get("split", "test") if results[0].scores else "?"
    print(f"# {', '.join(seeds.keys)} = {', '.join(seeds.values)} on **{split}**"
          + (" (REPORT ONLY: val decides)" if split == "test" else ""))
    print("\nbetter / worse: the CI excludes 0 on that side; at the edge: a bound within its"
          " Monte-Carlo error of 0 (decision 0248).\n")
    names = list(table[0][1])
    for part in (names[:len(names) // 2 + 1], names[len(names) // 2 + 1:]):
        print("| seed | " + " | ".join(part) + " |")
        print("|---|" + "---|" * len(part))
        for seed, row in table:
            print(f"| {seed} | " + " | ".join(row.get(n, "—") for n in part) + " |")
        print()
    sys.exit(1 if missing else 0)


if __name__ == "__main__":
    main()
