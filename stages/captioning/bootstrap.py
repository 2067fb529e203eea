"""Sequence-level bootstrap CIs of the caption metrics (`metrics.py`), and how far their bounds
are from settled.

CIs resample *sequences* (stratified by weather), then frames within them: frames of one route
are not independent draws of a weather (decision 0110). A replicate is a sum of per-frame `STATS`
rows, so every metric of every replicate is one matrix product. Of the stages only `score`
reads this module (the CLI's table claims, compare and sweep do too), so an edit here re-keys
no training stage (decision 0248).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .metrics import _clean, metrics_from_sums, natural_key


def _draw_counts(rng: np.random.Generator, b: int, n: int) -> np.ndarray:
    """(b × n) counts: each of b replicates draws n of n items with replacement."""
    draws = rng.integers(0, n, size=(b, n))
    return np.bincount((np.arange(b)[:, None] * n + draws).ravel(),
                       minlength=b * n).reshape(b, n)


def stratum_replicates(stats: np.ndarray, strata: Sequence, n_boot: int, seed: int,
                       block: int = 100) -> dict[str, np.ndarray]:
    """Bootstrap replicate sums per stratum: {stratum: (n_boot × width)}, each replicate
    resampling a stratum's frames (rows) with replacement, keeping its size. The per-sequence
    CIs use it with strata = sequences: frame-to-frame variation within one route."""
    rng = np.random.default_rng(seed)
    strata = np.asarray([str(x) for x in strata])
    out = {}
    for name in sorted(set(strata.tolist()), key=natural_key):
        part = stats[strata == name]
        n = part.shape[0]
        reps = []
        for start in range(0, n_boot, block):
            b = min(block, n_boot - start)
            reps.append(_draw_counts(rng, b, n) @ part)
        out[name] = np.concatenate(reps) if reps else np.zeros((0, stats.shape[1]))
    return out


RESAMPLING = ("sequences, stratified by weather (each replicate draws as many sequences of a "
              "weather as it has, with replacement), then frames within each drawn sequence")


def sequences_by_weather(weather: Sequence, seq: Sequence) -> dict[str, list[str]]:
    """{weather: [its sequences]} (natural order); a sequence with two weathers is an error."""
    weather_of: dict[str, str] = {}
    for s, w in zip(seq, weather):
        s, w = str(s), str(w)
        if weather_of.setdefault(s, w) != w:
            raise ValueError(f"sequence {s} has frames of two weathers ({weather_of[s]!r}, {w!r})")
    out: dict[str, list[str]] = {}
    for s in sorted(weather_of, key=natural_key):
        out.setdefault(weather_of[s], []).append(s)
    return {w: out[w] for w in sorted(out, key=natural_key)}


def sequence_replicates(stats: np.ndarray, weather: Sequence, seq: Sequence, n_boot: int,
                        seed: int, block: int = 100) -> dict[str, np.ndarray]:
    """Two-stage bootstrap replicate sums per weather: {weather: (n_boot × width)}.

    The unit resampled is the sequence (a route): within each weather, a replicate draws as many
    of its sequences as it has, with replacement, and within each drawn sequence as many of its
    frames as it has, with replacement (a sequence drawn twice gets two frame draws). Weathers
    are drawn independently, so the replicate of everything is the sum over weathers. With one
    sequence of a weather, its interval only reflects frames of that one route."""
    rng = np.random.default_rng(seed)
    seq_labels = np.asarray([str(s) for s in seq])
    groups = sequences_by_weather(weather, seq)
    rows = {s: np.flatnonzero(seq_labels == s) for ss in groups.values() for s in ss}
    out = {}
    for w, members in groups.items():
        k = len(members)
        reps = []
        for start in range(0, n_boot, block):
            b = min(block, n_boot - start)
            mult = _draw_counts(rng, b, k)
            acc = np.zeros((b, stats.shape[1]))
            for j, s in enumerate(members):
                part = stats[rows[s]]
                n, m = part.shape[0], mult[:, j]
                if not m.any():
                    continue
                rep = np.repeat(np.arange(b), m * n)
                draws = rng.integers(0, n, size=rep.size)
                acc += np.bincount(rep * n + draws, minlength=b * n).reshape(b, n) @ part
            reps.append(acc)
        out[w] = np.concatenate(reps) if reps else np.zeros((0, stats.shape[1]))
    return out


def intervals(replicate_sums: np.ndarray, level: float = 0.95) -> dict[str, list[float | None]]:
    """Percentile intervals of every metric over replicate sums (n_boot × len(STATS))."""
    return _bounds(replicate_sums, level, mc=False)[0]


def _bounds(replicate_sums: np.ndarray, level: float, mc: bool = True) -> tuple[dict, dict]:
    """(`intervals`, and with `mc` each bound's Monte-Carlo interval per metric:
    `percentile_mc_interval`), from one pass over the replicates' metrics."""
    q = [(1 - level) / 2 * 100, (1 + level) / 2 * 100]
    ci, mc_of = {}, {}
    for name, values in metrics_from_sums(replicate_sums).items():
        ok = values[np.isfinite(values)]
        ci[name] = [float(v) for v in np.percentile(ok, q)] if ok.size else [None, None]
        if mc:
            mc_of[name] = [percentile_mc_interval(ok, v) for v in q] if ok.size else None
    return ci, mc_of


def bootstrap(stats: np.ndarray, weather: Sequence, seq: Sequence, n_boot: int, seed: int,
              level: float = 0.95) -> dict[str, list[float | None]]:
    """Percentile CIs over all frames from the sequence-level bootstrap."""
    reps = sequence_replicates(stats, weather, seq, n_boot, seed)
    return intervals(sum(reps.values(), np.zeros((n_boot, stats.shape[1]))), level)


def bootstrap_all(stats: np.ndarray, weather: Sequence, seq: Sequence, n_boot: int, seed: int,
                  level: float = 0.95, per_sequence: bool = True,
                  replicates: dict[str, np.ndarray] | None = None) -> dict[str, dict]:
    """CIs overall and per weather from one sequence-level resampling (`sequence_replicates`;
    `replicates`: that of `stats` with this seed, when the caller drew it already), per sequence
    from frames within it (unless `per_sequence` is False: a baseline's are not reported);
    `resampling` names the unit and the counts."""
    reps = replicates or sequence_replicates(stats, weather, seq, n_boot, seed)
    total = sum(reps.values(), np.zeros((n_boot, stats.shape[1])))
    groups = sequences_by_weather(weather, seq)
    overall, weathers = _bounds(total, level), {w: _bounds(r, level) for w, r in reps.items()}
    out = {"resampling": {"unit": "sequence", "strata": "weather", "within": "frames",
                          "replicates": n_boot, "description": RESAMPLING,
                          "sequences_per_weather": {w: len(s) for w, s in groups.items()}},
           "overall": overall[0], "per_weather": {w: b[0] for w, b in weathers.items()},
           # each bound's Monte-Carlo interval, for a claim that reads a CI against a threshold
           "mc": {"overall": overall[1], "per_weather": {w: b[1] for w, b in weathers.items()}}}
    if per_sequence:
        frames = stratum_replicates(stats, seq, n_boot, seed + 1)
        out["per_sequence"] = {s: intervals(r, level) for s, r in frames.items()}
    return out


def columns(replicates: dict[str, np.ndarray], part) -> dict[str, np.ndarray]:
    """The replicate sums of some of the stats' columns (`part`: a slice or column indices):
    one resampling of [stats, other, …] serves `bootstrap_all` of each and their
    `paired_differences`."""
    return {w: r[:, part] for w, r in replicates.items()}


def percentile_mc_interval(values: np.ndarray, q: float, z: float = 1.96) -> list[float]:
    """Where the q-th percentile of `values` would fall with other Monte-Carlo draws: the order
    statistics at ranks n·p ± z·√(n·p·(1 − p)), p = q / 100 (the binomial interval of a sample
    quantile, ≈ 95 % at z = 1.96). A bootstrap CI's bound is such a percentile. When this interval
    holds 0, which side of 0 the bound lands on is the draw's call, not the data's (decision
    0248: 1,000 and 2,000 replicates put one bound on either side of 0, decision 0235)."""
    s = np.sort(np.asarray(values, float))
    n, p = s.size, q / 100
    half = z * np.sqrt(n * p * (1 - p))
    lo = int(np.clip(np.floor(n * p - half), 0, n - 1))
    hi = int(np.clip(np.ceil(n * p + half), 0, n - 1))
    return [float(s[lo]), float(s[hi])]


def paired_difference(stats: np.ndarray, other: np.ndarray, weather: Sequence, seq: Sequence,
                      n_boot: int, seed: int, level: float = 0.95,
                      metric: str = "f1", replicates: dict[str, np.ndarray] | None = None
                      ) -> dict:
    """`metric`(stats) − `metric`(other) on the same frames, with a *paired* sequence-level
    bootstrap: every replicate resamples one set of sequences and frames (`sequence_replicates`)
    for both, so the interval is of the difference itself, not two intervals compared (the
    other's figure is an estimate too). Overall and per weather: {"diff", "ci", "p_better",
    "ci_mc", "edge"}: p_better = the share of replicates in which `stats` scores higher;
    ci_mc = each bound's Monte-Carlo interval (`percentile_mc_interval`); edge = one of them
    holds 0 without being the single point 0, so whether the CI excludes 0 is not settled by
    this many replicates (a bound on an atom at 0, two models that agree, cannot move off it)."""
    return paired_differences(stats, other, weather, seq, n_boot, seed, level, (metric,),
                              replicates)[metric]


def paired_differences(stats: np.ndarray, other: np.ndarray, weather: Sequence, seq: Sequence,
                       n_boot: int, seed: int, level: float = 0.95,
                       metrics: Sequence[str] = ("f1",),
                       replicates: dict[str, np.ndarray] | None = None) -> dict[str, dict]:
    """`paired_difference` of each of `metrics`, from one set of replicates: the same draws
    that separate calls with this seed would make, resampled once (`replicates`: the
    `sequence_replicates` of [stats, other] with this seed, when the caller drew it already)."""
    width = stats.shape[1]
    reps = replicates or sequence_replicates(np.concatenate([stats, other], axis=1), weather,
                                             seq, n_boot, seed)
    labels = np.asarray([str(w) for w in weather])
    q = [(1 - level) / 2 * 100, (1 + level) / 2 * 100]

    def compare(metric: str, rows: np.ndarray, replicate_sums: np.ndarray) -> dict:
        point = (metrics_from_sums(stats[rows].sum(0))[metric]
                 - metrics_from_sums(other[rows].sum(0))[metric])
        d = (metrics_from_sums(replicate_sums[:, :width])[metric]
             - metrics_from_sums(replicate_sums[:, width:])[metric])
        d = d[np.isfinite(d)]
        if not d.size:
            return {"diff": _clean(point), "ci": [None, None], "p_better": None,
                    "ci_mc": None, "edge": None}
        ci_mc = [percentile_mc_interval(d, v) for v in q]
        return {"diff": _clean(point), "ci": [float(v) for v in np.percentile(d, q)],
                "p_better": float((d > 0).mean()),
                "ci_mc": ci_mc, "edge": any(lo <= 0 <= hi and lo < hi for lo, hi in ci_mc)}

    total = sum(reps.values(), np.zeros((n_boot, 2 * width)))
    every = np.ones(len(labels), bool)
    return {m: {"metric": m, "level": level, "unit": "sequence", **compare(m, every, total),
                "per_weather": {w: compare(m, labels == w, r) for w, r in reps.items()}}
            for m in metrics}


__all__ = ["RESAMPLING", "bootstrap", "bootstrap_all", "columns", "stratum_replicates",
           "sequence_replicates", "sequences_by_weather", "intervals", "paired_difference",
           "paired_differences", "percentile_mc_interval"]
