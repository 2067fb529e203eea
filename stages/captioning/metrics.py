"""Caption-as-detection metrics (design.md §5; definitions in docs/captions.md).

Each frame reduces to a row of additive counts (`STATS`); every metric is a ratio of column
sums, so overall / per-weather / per-sequence scores and bootstrap replicates are all one matrix
product over the same per-frame table. The CIs are in `bootstrap.py`: `detect_predict` chooses
its thresholds with these metrics, so an edit to the resampling must not re-key it (decision 0248).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .parse import ParsedObject
from .sectors import WIDTH_DEG
from .vocab import WORD_ID

STATS = ("tp", "n_pred", "n_gt", "range_abs", "range_n", "az_abs", "az_n", "bearing_ok",
         "bearing_n", "halluc", "failed", "frames", "near_n", "near_range_abs", "near_az_abs",
         "near_az_n")
_C = {name: i for i, name in enumerate(STATS)}
METRICS = ("f1", "precision", "recall", "range_mae", "bearing_acc", "azimuth_mae",
           "hallucination", "parse_failure_rate", "near_share", "near_range_mae",
           "near_azimuth_mae")
# The *near* pairs: matched pairs that are the same object as a detector's true positive would
# be, |Δrange| <= NEAR_RANGE_M and |Δazimuth| <= NEAR_AZIMUTH_DEG (the same sector when a
# caption gives no azimuth). The plain MAEs average every class-gated pair, a missed object
# paired with another of its class included; the near ones measure localisation alone, with
# near_share saying how many pairs that is (decision 0212).
NEAR_RANGE_M, NEAR_AZIMUTH_DEG = 4.0, 8.0
# Hungarian cost = |Δrange| + AZ_TIEBREAK·|Δazimuth°|: range decides, azimuth breaks ties.
AZ_TIEBREAK = 1e-3
_MISSING_RANGE_COST = 1e6  # an object without a range is matched last, and not in the MAE


def _arrays(frames: Sequence[Sequence[ParsedObject]]):
    """Flat per-object arrays: frame index, class id, range, azimuth, sector (-1 unknown)."""
    objs = [(i, o) for i, f in enumerate(frames) for o in f]
    n = len(objs)
    frame = np.fromiter((i for i, _ in objs), dtype=np.int64, count=n)
    cls = np.fromiter((WORD_ID[o.cls] for _, o in objs), dtype=np.int64, count=n)
    rng = np.fromiter((np.nan if o.range_m is None else o.range_m for _, o in objs),
                      dtype=float, count=n)
    az = np.fromiter((np.nan if o.azimuth_deg is None else o.azimuth_deg for _, o in objs),
                     dtype=float, count=n)
    sec = np.fromiter((-1 if o.sector is None else o.sector for _, o in objs),
                      dtype=np.int64, count=n)
    return frame, cls, rng, az, sec


def _pair_cost(pr, pa, ps, gr, ga, gs):
    """Matching cost between predicted and GT objects (broadcasts)."""
    dr = np.abs(pr - gr)
    dr = np.where(np.isfinite(dr), dr, _MISSING_RANGE_COST)
    da = np.abs(pa - ga)
    # No azimuth in degrees (prose): compare sectors instead, in degrees of sector width.
    dsec = np.where((ps >= 0) & (gs >= 0), np.abs(ps - gs) * WIDTH_DEG, 0.0)
    return dr + AZ_TIEBREAK * np.where(np.isfinite(da), da, dsec)


def _counts(frames: np.ndarray, classes: np.ndarray, n: int) -> np.ndarray:
    """(n, classes) objects per frame and class."""
    n_cls = len(WORD_ID)
    return np.bincount(frames * n_cls + classes, minlength=n * n_cls).reshape(n, n_cls)


def _match(g, p, g_count: np.ndarray, p_count: np.ndarray):
    """(pred index, GT index) of every scored pair: within each (frame, class) group present on
    both sides, the Hungarian assignment on `_pair_cost` (no distance gate). `g`, `p`: the
    `_arrays` of the GT and predicted frames; `*_count`: their `_counts`."""
    from scipy.optimize import linear_sum_assignment

    (gf, gc, gr, ga, gs), (pf, pc, pr, pa, ps) = g, p
    n_cls = len(WORD_ID)
    g_key, p_key = gf * n_cls + gc, pf * n_cls + pc
    g_order, p_order = np.argsort(g_key, kind="stable"), np.argsort(p_key, kind="stable")
    g_sorted, p_sorted = g_key[g_order], p_key[p_order]
    both = np.flatnonzero((g_count > 0).ravel() & (p_count > 0).ravel())
    g_lo, g_hi = np.searchsorted(g_sorted, both), np.searchsorted(g_sorted, both, "right")
    p_lo, p_hi = np.searchsorted(p_sorted, both), np.searchsorted(p_sorted, both, "right")
    single = (g_hi - g_lo == 1) & (p_hi - p_lo == 1)
    # 1×1 groups (the common case) pair directly; larger ones go through the Hungarian solver.
    pi, gi = [p_order[p_lo[single]]], [g_order[g_lo[single]]]
    for k in np.flatnonzero(~single):
        gidx, pidx = g_order[g_lo[k]:g_hi[k]], p_order[p_lo[k]:p_hi[k]]
        cost = _pair_cost(pr[pidx, None], pa[pidx, None], ps[pidx, None],
                          gr[None, gidx], ga[None, gidx], gs[None, gidx])
        rows, cols = linear_sum_assignment(cost)
        pi.append(pidx[rows])
        gi.append(gidx[cols])
    return np.concatenate(pi).astype(np.int64), np.concatenate(gi).astype(np.int64)


def matched_pairs(gt: Sequence[Sequence[ParsedObject]],
                  pred: Sequence[Sequence[ParsedObject]]) -> dict[str, np.ndarray]:
    """The pairs `frame_stats` scores, one entry each: `frame` (index), `range_err` and
    `azimuth_err` (absolute; NaN where a side lacks the number) and `near` (the same object,
    by the gate `frame_stats` uses)."""
    n = len(gt)
    if len(pred) != n:
        raise ValueError(f"{len(pred)} prediction frames for {n} GT frames")
    g, p = _arrays(gt), _arrays(pred)
    pi, gi = _match(g, p, _counts(g[0], g[1], n), _counts(p[0], p[1], n))
    dr, da, _, near = _pair_errors(g, p, pi, gi)
    return {"frame": p[0][pi], "range_err": dr, "azimuth_err": da, "near": near}


def _pair_errors(g, p, pi, gi):
    """|Δrange|, |Δazimuth|, same-sector and near for the matched pairs (pi, gi); one rule for
    `frame_stats` and `matched_pairs`, so a breakdown counts near pairs as the score does."""
    dr, da = np.abs(p[2][pi] - g[2][gi]), np.abs(p[3][pi] - g[3][gi])
    same_sector = (p[4][pi] >= 0) & (g[4][gi] >= 0) & (p[4][pi] == g[4][gi])
    # NaN (a missing range or azimuth) compares False: such a pair is never near
    near = (dr <= NEAR_RANGE_M) & np.where(np.isfinite(da), da <= NEAR_AZIMUTH_DEG, same_sector)
    return dr, da, same_sector, near


def frame_stats(gt: Sequence[Sequence[ParsedObject]], pred: Sequence[Sequence[ParsedObject]],
                failed: Sequence[bool] | None = None) -> np.ndarray:
    """Per-frame counts (n_frames × len(STATS)) for GT and predicted objects of each frame."""
    n = len(gt)
    if len(pred) != n:
        raise ValueError(f"{len(pred)} prediction frames for {n} GT frames")
    out = np.zeros((n, len(STATS)))
    out[:, _C["frames"]] = 1
    if failed is not None:
        out[:, _C["failed"]] = np.asarray(failed, dtype=float)
    gf, gc, gr, ga, gs = _arrays(gt)
    pf, pc, pr, pa, ps = _arrays(pred)
    g_count, p_count = _counts(gf, gc, n), _counts(pf, pc, n)
    out[:, _C["tp"]] = np.minimum(g_count, p_count).sum(1)
    out[:, _C["n_gt"]] = g_count.sum(1)
    out[:, _C["n_pred"]] = p_count.sum(1)
    halluc = g_count[pf, pc] == 0
    out[:, _C["halluc"]] = np.bincount(pf[halluc], minlength=n)

    # class-gated: pairs within each (frame, class) group present on both sides
    g, p = (gf, gc, gr, ga, gs), (pf, pc, pr, pa, ps)
    pi, gi = _match(g, p, g_count, p_count)
    frame = pf[pi]
    dr, da, same_sector, near = _pair_errors(g, p, pi, gi)
    has_r, has_a = np.isfinite(dr), np.isfinite(da)
    has_s = (ps[pi] >= 0) & (gs[gi] >= 0)
    for col, weights in (("range_abs", np.where(has_r, dr, 0.0)), ("range_n", has_r),
                         ("az_abs", np.where(has_a, da, 0.0)), ("az_n", has_a),
                         ("bearing_ok", same_sector), ("bearing_n", has_s),
                         ("near_n", near), ("near_range_abs", np.where(near, dr, 0.0)),
                         ("near_az_abs", np.where(near & has_a, da, 0.0)),
                         ("near_az_n", near & has_a)):
        out[:, _C[col]] = np.bincount(frame, weights=weights.astype(float), minlength=n)
    return out


def _ratio(num, den):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1), np.nan)


def metrics_from_sums(s: np.ndarray) -> dict[str, np.ndarray]:
    """Metric arrays from summed STATS (last axis); NaN where a metric is undefined."""
    c = {name: s[..., i] for i, name in enumerate(STATS)}
    return {
        "f1": _ratio(2 * c["tp"], c["n_pred"] + c["n_gt"]),
        "precision": _ratio(c["tp"], c["n_pred"]),
        "recall": _ratio(c["tp"], c["n_gt"]),
        "range_mae": _ratio(c["range_abs"], c["range_n"]),
        "bearing_acc": _ratio(c["bearing_ok"], c["bearing_n"]),
        "azimuth_mae": _ratio(c["az_abs"], c["az_n"]),
        "hallucination": _ratio(c["halluc"], c["n_pred"]),
        "parse_failure_rate": _ratio(c["failed"], c["frames"]),
        "near_share": _ratio(c["near_n"], c["range_n"]),
        "near_range_mae": _ratio(c["near_range_abs"], c["near_n"]),
        "near_azimuth_mae": _ratio(c["near_az_abs"], c["near_az_n"]),
    }


def _clean(x) -> float | None:
    x = float(x)
    return None if np.isnan(x) else x


def summarise(stats: np.ndarray) -> dict[str, float | int | None]:
    """Micro-averaged metrics over the frames (rows) of `stats`; None = undefined."""
    m = {k: _clean(v) for k, v in metrics_from_sums(stats.sum(0)).items()}
    m["n_frames"] = int(stats.shape[0])
    return m


def by_group(stats: np.ndarray, labels: Sequence) -> dict[str, dict]:
    """summarise() per distinct label (e.g. weather, sequence), keys as strings, sorted."""
    labels = np.asarray([str(x) for x in labels])
    return {g: summarise(stats[labels == g]) for g in sorted(set(labels.tolist()), key=natural_key)}


def natural_key(s: str):
    """Sort key: numeric labels (sequences) in numeric order, before the others."""
    return (0, int(s), "") if s.isdigit() else (1, 0, s)


def score_frames(stats: np.ndarray, weather: Sequence, seq: Sequence) -> dict:
    """{"overall", "per_weather", "per_sequence"} from per-frame stats."""
    return {"overall": summarise(stats), "per_weather": by_group(stats, weather),
            "per_sequence": by_group(stats, seq)}


__all__ = ["STATS", "METRICS", "frame_stats", "summarise", "by_group", "score_frames",
           "metrics_from_sums", "matched_pairs", "natural_key"]
