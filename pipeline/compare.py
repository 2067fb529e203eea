"""`pipeline compare`: is one configuration better than another, on the same frames?

Each arm is a variant (as in `pipeline table`): the base config plus its overrides, computed
through `score`. Every arm after the first is compared with the first by the paired
sequence-level bootstrap that `score` uses: arm − base, each replicate resampling one set of
sequences and frames for both. A CI whose bound sits within its own Monte-Carlo error of 0 is
marked "at the edge" (decision 0248).

Val decides, test reports: the comparison is on `score.split=val` unless a `-s score.split=…`
says otherwise, and a test comparison is labelled as a report that no choice may be made from.
`--seeds key=0,1,2` runs every arm at each value of a seed key and pairs arm and base seed by
seed: the rules in docs/decisions are written over several seeds.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from . import framestats
from .errors import PipelineError
from .table import TableRequest, Variant, VariantResult

# (metric, heading, higher is better, digits)
METRICS: tuple[tuple[str, str, bool, int], ...] = (
    ("f1", "F1", True, 3), ("range_mae", "range MAE (m)", False, 2),
    ("azimuth_mae", "azimuth MAE (°)", False, 2), ("hallucination", "hallucination", False, 3))
MODELS = ("captioner", "head")


@dataclass(frozen=True)
class Seeds:
    """`key=v1,v2,…`: the arms are run once per value of `key`; `k1,k2=v1,v2,…` sets every
    key to the value together (e.g. every training seed of the pipeline at once)."""
    keys: tuple[str, ...]
    values: tuple[str, ...]

    @classmethod
    def parse(cls, text: str) -> "Seeds":
        keys, sep, values = text.partition("=")
        names = tuple(k.strip() for k in keys.split(","))
        items = tuple(v.strip() for v in values.split(",") if v.strip())
        if not sep or not all(names) or not items:
            raise PipelineError(f"--seeds {text!r}: expected key.path=v1,v2,… "
                                "(e.g. finetune.seed=0,1,2, or "
                                "align.seed,detect.seed,finetune.seed=0,1,2)")
        if len(set(names)) != len(names):
            raise PipelineError(f"--seeds {text!r}: a key is named twice")
        return cls(names, items)


def split_of(sets: Sequence[str], arms: Sequence[Variant]) -> tuple[list[str], str | None]:
    """The base `-s` items with `score.split=val` added unless a `-s` item or an arm names a
    split (val decides); and the split the `-s` items name, if any."""
    named = [s.partition("=")[2].strip() for s in sets if s.partition("=")[0].strip()
             == "score.split"]
    if any(o.partition("=")[0].strip() == "score.split" for a in arms for o in a.overrides):
        raise PipelineError("an arm sets score.split: arms must be compared on the same split; "
                            "give it once, as -s score.split=val|test")
    return ([*sets] if named else [*sets, "score.split=val"]), (named[-1] if named else None)


def expand(arms: Sequence[Variant], seeds: Seeds | None) -> list[list[Variant]]:
    """One list of arms per seed value (the arms themselves without `--seeds`)."""
    if seeds is None:
        return [list(arms)]
    return [[Variant(f"{a.name}@{v}", (*a.overrides, *(f"{k}={v}" for k in seeds.keys)))
             for a in arms] for v in seeds.values]


def _stats_path(result: VariantResult, model: str):
    path = result.frame_stats if model == "captioner" else result.head_frame_stats
    if path is None:
        what = ("frame_stats.npz" if model == "captioner" else
                "head_frame_stats.npz (is detect.enabled true for it?)")
        raise PipelineError(f"arm {result.variant.name}: its score artifact has no {what}; "
                            "rerun its score with this code (pipeline run --only score)")
    return path


def compare(rounds: Sequence[Sequence[VariantResult]], model: str = "captioner",
            n_boot: int = 4000, seed: int = 0, level: float = 0.95) -> dict[str, Any]:
    """Each round (one per seed value) is [base, arm, …], all scored: arm − base per metric,
    overall and per weather, by the paired bootstrap on the frames both scored."""
    from stages.captioning.bootstrap import paired_differences, sequences_by_weather

    if model not in MODELS:
        raise PipelineError(f"--model {model!r}: expected one of {', '.join(MODELS)}")
    splits = {r.scores.get("split", "test") for rnd in rounds for r in rnd}
    if len(splits) != 1:
        raise PipelineError(f"the arms were scored on different splits: {sorted(splits)}")
    rows = []
    for rnd in rounds:
        base = framestats.load(_stats_path(rnd[0], model))
        for arm in rnd[1:]:
            pair = framestats.paired(framestats.load(_stats_path(arm, model)), base)
            if pair is None:
                raise PipelineError(f"arm {arm.variant.name} and base {rnd[0].variant.name} "
                                    "share no scored frame")
            diffs = paired_differences(*pair, n_boot, seed, level, [m[0] for m in METRICS])
            per_weather = sequences_by_weather(pair[2], pair[3])
            rows.append({"arm": arm.variant.name, "base": rnd[0].variant.name,
                         "overrides": list(arm.variant.overrides), "n_frames": len(pair[0]),
                         "n_sequences": len(set(pair[3].tolist())),
                         "sequences_per_weather": {w: len(q) for w, q in per_weather.items()},
                         "differences": diffs})
    return {"split": splits.pop(), "model": model, "replicates": n_boot, "level": level,
            "rows": rows, "means": _means(rows, len(rounds))}


def _means(rows: list[dict], n_rounds: int) -> list[dict]:
    """Per arm (seed suffix dropped), the mean over seeds of each metric's difference."""
    if n_rounds < 2:
        return []
    by_arm: dict[str, list[dict]] = {}
    for r in rows:
        by_arm.setdefault(r["arm"].rpartition("@")[0], []).append(r)
    out = []
    for arm, rs in by_arm.items():
        mean, better, worse = {}, {}, {}
        for m, _, higher, _ in METRICS:
            vals = [r["differences"][m]["diff"] for r in rs]
            mean[m] = None if None in vals else sum(vals) / len(vals)
            sides = [_side(r["differences"][m], higher) for r in rs]
            better[m], worse[m] = sides.count("better"), sides.count("worse")
        out.append({"arm": arm, "seeds": len(rs), "diff": mean, "better": better,
                    "worse": worse})
    return out


def _side(d: dict, higher: bool) -> str | None:
    """"better" / "worse" when the CI excludes 0 on that side and is not at the edge."""
    from stages.captioning.report import paired_side

    return None if d.get("edge") else paired_side(d, higher)


def render(result: dict[str, Any]) -> str:
    """The comparison as markdown: one row per arm (and seed), then per weather."""
    from stages.captioning.report import paired_cell

    pct = f"{result['level'] * 100:g}%"
    split = result["split"]
    lines = [f"# arm − base on **{split}** ({result['model']}; paired {pct} CIs, "
             f"{result['replicates']} replicates resampling sequences within weather, then "
             "frames)", ""]
    if split == "test":
        lines += ["> **TEST SPLIT — REPORT ONLY.** Val decides, test reports: no choice may be "
                  "made from these figures. Compare on val (the default) to choose.", ""]
    heads = [h for _, h, _, _ in METRICS]
    lines += ["| arm | base | frames | sequences | " + " | ".join(heads) + " |",
              "|---|---|---|---|" + "---|" * len(heads)]
    for r in result["rows"]:
        cells = [paired_cell(r["differences"][m], higher, digits)
                 for m, _, higher, digits in METRICS]
        lines.append(f"| {r['arm']} | {r['base']} | {r['n_frames']} | {r['n_sequences']} | "
                     + " | ".join(cells) + " |")
    for mean in result["means"]:
        cells = ["—" if mean["diff"][m] is None else
                 f"{mean['diff'][m]:+.{digits}f}" + _counts(mean, m)
                 for m, _, _, digits in METRICS]
        lines.append(f"| **{mean['arm']}, mean of {mean['seeds']} seeds** | | | | "
                     + " | ".join(cells) + " |")
    lines += ["", "F1: above 0 is better; errors and hallucination: below 0 is better. \"at the "
              "edge\": a bound's Monte-Carlo interval holds 0, so more replicates (score."
              "bootstrap) may move it across 0 (decision 0248). A mean row counts the seeds "
              "whose CI is better or worse (not at the edge).", ""]
    for r in result["rows"]:
        weathers = list(r["differences"]["f1"].get("per_weather") or {})
        if not weathers:
            continue
        n_seq = r.get("sequences_per_weather", {})
        lines += [f"## {r['arm']} − {r['base']}, per weather", "",
                  "| weather | sequences | " + " | ".join(heads) + " |",
                  "|---|---|" + "---|" * len(heads)]
        for w in weathers:
            cells = [paired_cell(r["differences"][m]["per_weather"].get(w) or {}, higher,
                                 digits)
                     for m, _, higher, digits in METRICS]
            lines.append(f"| {w} | {n_seq.get(w, '?')} | " + " | ".join(cells) + " |")
        few = [w for w in weathers if n_seq.get(w, 0) < 3]
        if few:
            lines += ["", f"{', '.join(few)}: fewer than 3 sequences; the interval reflects "
                      "frames of the same route(s) and says little about the weather."]
        lines.append("")
    return "\n".join(lines)


def _counts(mean: dict, metric: str) -> str:
    """" (better on 2, worse on 1 of 3)": the seeds whose CI excludes 0 on each side."""
    parts = [f"{side} on {mean[side][metric]}" for side in ("better", "worse")
             if mean[side][metric]]
    return f" ({', '.join(parts)} of {mean['seeds']})" if parts else ""


def compare_arms(req: TableRequest, arms: Sequence[Variant], *, model: str = "captioner",
                 seeds: Seeds | None = None, run: bool = False) -> tuple[dict | None, list]:
    """Collect (with `run`: compute) every arm at every seed, then compare. Returns the
    comparison (None when an arm is missing or failed) and every round's results."""
    from .table import check_distinct, collect

    if len(arms) < 2:
        raise PipelineError("compare needs two arms at least: --variant base:… --variant arm:…")
    check_distinct(arms)
    rounds = [collect(req, rnd, run=run) for rnd in expand(arms, seeds)]
    if any(r.scores is None for rnd in rounds for r in rnd):
        return None, rounds
    res = (rounds[0][0].scores.get("ci") or {}).get("resampling") or {}
    level = float((rounds[0][0].scores.get("ci") or {}).get("level", 0.95))
    return compare(rounds, model, int(res.get("replicates", 4000)), 0, level), rounds
