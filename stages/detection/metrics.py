"""BEV average precision with rotated boxes, as K-RADAR scores its detectors (docs/detection.md).

A box is (x, y, l, w, heading_deg) in the radar frame (x forward, y left; `l` along the
heading). Overlap is the exact area of the intersection of two rotated rectangles (convex
polygon clipping, Sutherland–Hodgman), so no geometry library is needed.

AP follows the KITTI protocol K-RADAR's devkit evaluates with (OpenPCDet's kitti_eval): per
class, detections of all frames sorted by confidence; within a frame each detection, in
confidence order, takes the unmatched ground-truth box of its class it overlaps most, a true
positive when that IoU ≥ the threshold, else (a miss or a duplicate) a false positive; the
precision envelope is averaged over 40 recall points (R40). Both sides are cut to the
evaluation region first (box centre inside it): `KRADAR_REGION`, the v2 multi-class region.

Every frame's detections are matched once; the AP of any set of frames (a weather, a bootstrap
replicate) then only re-weights those per-detection outcomes, so the sequence bootstrap is a few
cumulative sums, not a re-match.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

AP_CLASSES = ("Sedan", "Bus or Truck")      # K-RADAR's detection classes (v2 configs)
IOU_THRESHOLDS = (0.3, 0.5)
RECALL_POINTS = 40


@dataclass(frozen=True)
class Region:
    """An axis-aligned BEV evaluation region in the radar frame (metres)."""
    name: str
    x: tuple[float, float]
    y: tuple[float, float]

    def contains(self, x, y):
        x, y = np.asarray(x, float), np.asarray(y, float)
        return (x >= self.x[0]) & (x <= self.x[1]) & (y >= self.y[0]) & (y <= self.y[1])

    def as_json(self) -> dict:
        return {"name": self.name, "x_m": list(self.x), "y_m": list(self.y)}


# The devkit's v2.0 multi-class configs ("0~72, -16~16, -2~7.6"; Sedan + Bus or Truck). BEV
# ignores z. The v1.0 benchmark region (|y| ≤ 6.4 m, Sedan only) is narrower than one lane pair.
KRADAR_REGION = Region("K-RADAR v2 multi-class (x 0-72 m, y -16-16 m)", (0.0, 72.0), (-16.0, 16.0))


# ----------------------------------------------------------------------------- geometry
def corners(box: Sequence[float]) -> np.ndarray:
    """The 4 corners (counter-clockwise) of a BEV box (x, y, l, w, heading_deg)."""
    x, y, l, w, heading = (float(v) for v in box[:5])
    c, s = math.cos(math.radians(heading)), math.sin(math.radians(heading))
    local = np.array([[l / 2, w / 2], [-l / 2, w / 2], [-l / 2, -w / 2], [l / 2, -w / 2]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def polygon_area(poly: np.ndarray) -> float:
    """Shoelace area of a simple polygon (vertices in order; 0 for fewer than 3)."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland–Hodgman: `subject` ∩ `clip`, both convex and counter-clockwise."""
    out = list(subject)
    for i in range(len(clip)):
        if not out:
            break
        a, b = clip[i], clip[(i + 1) % len(clip)]
        edge = b - a
        inside = [edge[0] * (p[1] - a[1]) - edge[1] * (p[0] - a[0]) >= 0 for p in out]
        nxt = []
        for j, p in enumerate(out):
            q, q_in = out[j - 1], inside[j - 1]
            if inside[j] != q_in:  # the segment q → p crosses the clip edge
                d = p - q
                den = edge[0] * d[1] - edge[1] * d[0]
                t = (edge[1] * (q[0] - a[0]) - edge[0] * (q[1] - a[1])) / den
                nxt.append(q + t * d)
            if inside[j]:
                nxt.append(p)
        out = nxt
    return np.array(out).reshape(-1, 2)


def bev_iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two rotated BEV boxes."""
    area_a, area_b = float(a[2]) * float(a[3]), float(b[2]) * float(b[3])
    reach = 0.5 * (math.hypot(a[2], a[3]) + math.hypot(b[2], b[3]))
    if math.hypot(a[0] - b[0], a[1] - b[1]) >= reach or area_a <= 0 or area_b <= 0:
        return 0.0
    inter = polygon_area(clip_convex(corners(a), corners(b)))
    return inter / (area_a + area_b - inter)


# ----------------------------------------------------------------------------- matching and AP
def match_frame(det: np.ndarray, scores: np.ndarray, gt: np.ndarray,
                threshold: float) -> np.ndarray:
    """True-positive flag of each detection of one frame and class (greedy in score order;
    a second detection of an already-matched object is a false positive)."""
    tp = np.zeros(len(det), bool)
    taken = np.zeros(len(gt), bool)
    for i in np.argsort(-scores, kind="stable"):
        best, best_iou = -1, threshold
        for j in range(len(gt)):
            if not taken[j]:
                iou = bev_iou(det[i], gt[j])
                if iou >= best_iou:
                    best, best_iou = j, iou
        if best >= 0:
            tp[i], taken[best] = True, True
    return tp


def ap_from_outcomes(scores: np.ndarray, tp: np.ndarray, n_gt, weights: np.ndarray | None = None,
                     points: int = RECALL_POINTS) -> np.ndarray:
    """R`points` AP from per-detection (score, TP flag); `weights` (replicates × detections,
    frame multiplicities) gives one AP per replicate, with `n_gt` one GT count per replicate.
    NaN where there is no ground truth."""
    order = np.argsort(-scores, kind="stable")
    tp = tp[order].astype(float)
    w = np.ones((1, len(tp))) if weights is None else np.asarray(weights, float)[:, order]
    n_gt = np.atleast_1d(np.asarray(n_gt, float))
    ctp, cfp = np.cumsum(w * tp, axis=1), np.cumsum(w * (1 - tp), axis=1)
    out = np.full(len(w), np.nan)
    levels = np.arange(1, points + 1) / points
    for k in range(len(w)):
        if n_gt[k] <= 0:
            continue
        if not len(tp):
            out[k] = 0.0
            continue
        with np.errstate(invalid="ignore", divide="ignore"):
            prec = np.where(ctp[k] + cfp[k] > 0, ctp[k] / (ctp[k] + cfp[k]), 0.0)
        rec = ctp[k] / n_gt[k]
        envelope = np.maximum.accumulate(prec[::-1])[::-1]
        idx = np.searchsorted(rec, levels - 1e-9)  # first detection reaching each recall level
        hit = idx < len(rec)
        out[k] = float(envelope[idx[hit]].sum() / points)
    return out


@dataclass
class Outcomes:
    """Per-detection outcomes of one (class, IoU threshold) over all frames."""
    frame: np.ndarray      # frame index of each detection
    score: np.ndarray
    tp: np.ndarray
    n_gt: np.ndarray       # ground-truth boxes per frame


def _boxes(objs: list[dict]) -> np.ndarray:
    return np.array([[o["x"], o["y"], o["l"], o["w"], o["heading_deg"]] for o in objs],
                    float).reshape(-1, 5)


def outcomes(gt: Sequence[list[dict]], det: Sequence[list[dict]], cls: str, threshold: float,
             region: Region = KRADAR_REGION) -> Outcomes:
    """Match every frame's detections of `cls` (dicts with class, score, x, y, l, w,
    heading_deg) against its GT objects of `cls`, both cut to `region`."""
    frames, scores, flags, n_gt = [], [], [], np.zeros(len(gt))
    for i, (g_objs, d_objs) in enumerate(zip(gt, det, strict=True)):
        g = [o for o in g_objs if o["class"] == cls and region.contains(o["x"], o["y"])]
        d = [o for o in d_objs if o["class"] == cls and region.contains(o["x"], o["y"])]
        n_gt[i] = len(g)
        if d:
            s = np.array([o["score"] for o in d], float)
            flags.append(match_frame(_boxes(d), s, _boxes(g), threshold))
            scores.append(s)
            frames.append(np.full(len(d), i))
    cat = (lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt))  # noqa: E731
    return Outcomes(cat(frames, int), cat(scores, float), cat(flags, bool), n_gt)


def _clean(x) -> float | None:
    return None if not np.isfinite(x) else float(x)


def average_precision(o: Outcomes, rows: np.ndarray | None = None) -> float | None:
    """AP over the frames `rows` (bool mask; None = all)."""
    keep = np.ones(len(o.n_gt), bool) if rows is None else rows
    sel = keep[o.frame]
    return _clean(ap_from_outcomes(o.score[sel], o.tp[sel], o.n_gt[keep].sum())[0])


def _natural(s: str):
    return (0, int(s), "") if s.isdigit() else (1, 0, s)


def evaluate(gt: Sequence[list[dict]], det: Sequence[list[dict]], weather: Sequence[str],
             seq: Sequence[str], *, classes: Sequence[str] = AP_CLASSES,
             thresholds: Sequence[float] = IOU_THRESHOLDS, region: Region = KRADAR_REGION,
             n_boot: int = 0, seed: int = 0, level: float = 0.95) -> dict:
    """BEV AP per class and IoU threshold: overall ("Total": pooled over all frames, as K-RADAR
    reports it), per weather, the mean over classes, and with `n_boot` sequence-stratified
    bootstrap percentile intervals of the overall and per-weather APs."""
    weather = np.asarray([str(w) for w in weather])
    seq = np.asarray([str(s) for s in seq])
    weathers = sorted(set(weather.tolist()), key=_natural)
    result: dict = {"region": region.as_json(), "recall_points": RECALL_POINTS,
                    "classes": list(classes), "iou_thresholds": list(thresholds),
                    "matching": "greedy by confidence, one GT per detection (KITTI/COCO)",
                    "overall": {}, "per_weather": {w: {} for w in weathers}, "n_gt": {}}
    if n_boot:
        result["ci"] = {"level": level, "overall": {}, "per_weather": {w: {} for w in weathers}}
        weights = _replicate_weights(seq, n_boot, seed)
    for cls in classes:
        for thr in thresholds:
            name = f"{cls}@{thr:g}"
            o = outcomes(gt, det, cls, thr, region)
            result["n_gt"][cls] = int(o.n_gt.sum())
            result["overall"][name] = average_precision(o)
            for w in weathers:
                result["per_weather"][w][name] = average_precision(o, weather == w)
            if n_boot:
                result["ci"]["overall"][name] = _interval(o, weights, None, level)
                for w in weathers:
                    result["ci"]["per_weather"][w][name] = _interval(o, weights, weather == w,
                                                                     level)
    for thr in thresholds:  # the class mean (mAP), where every class has ground truth
        for block in (result["overall"], *result["per_weather"].values()):
            vals = [block.get(f"{c}@{thr:g}") for c in classes]
            block[f"mean@{thr:g}"] = (None if any(v is None for v in vals)
                                      else float(np.mean(vals)))
    return result


def _replicate_weights(seq: np.ndarray, n_boot: int, seed: int) -> np.ndarray:
    """(n_boot × frames) multiplicities: frames resampled with replacement within each
    sequence (the caption metrics' stratified bootstrap, docs/captions.md)."""
    rng = np.random.default_rng(seed)
    w = np.zeros((n_boot, len(seq)))
    for s in sorted(set(seq.tolist()), key=_natural):
        idx = np.flatnonzero(seq == s)
        draws = rng.integers(0, len(idx), size=(n_boot, len(idx)))
        np.add.at(w, (np.arange(n_boot)[:, None], idx[draws]), 1.0)
    return w


def _interval(o: Outcomes, weights: np.ndarray, rows: np.ndarray | None,
              level: float) -> list[float | None]:
    w = weights if rows is None else weights * rows[None, :]
    aps = ap_from_outcomes(o.score, o.tp, w @ o.n_gt, weights=w[:, o.frame])
    aps = aps[np.isfinite(aps)]
    if not aps.size:
        return [None, None]
    q = [(1 - level) / 2 * 100, (1 + level) / 2 * 100]
    return [float(v) for v in np.percentile(aps, q)]
