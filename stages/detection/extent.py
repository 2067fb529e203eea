"""Sedan or Bus or Truck, told apart by the size and strength of the radar return (decisions 0228,
0245).

The head calls nearly every truck a Sedan (decision 0225), yet a truck is what a radar sees most
plainly: 10 m long and 25 dBsm against a sedan's 4.6 m and 10 dBsm (`scene.CLASS_SPECS`; K-RADAR's
buses and trucks are as long). A class-balanced logistic regression on the frame around an
object separates them: `detect` fits it on the train frames' GT sedans and trucks, and
`detect_predict` applies it to every detection the head calls either, with the logit above which
it says Bus or Truck chosen on val.

Its features, at the bin nearest an object's (range, azimuth) of the frame's power as row
z-scores against the train rows (`z`, as `visible_targets` uses):
- the strongest z of the 3 x 3 bins, and the number of bins with z above 1, 2 and 3 within
  ±`RANGE_M` and ±`AZIMUTH_DEG` (log1p): the window a 10 m return fills (0228);
- the window's return in dB over the rows' mean (10 log10 of its summed linear power: an RCS
  estimate, where a truck is 15 dB above a sedan) and the strongest bin's (0245);
- the counts above 1, 2 and 3 within ±`RANGE_M` and ±`CROSS_M` across the line of sight, an
  azimuth window as wide as a lane at every range: a truck 5 m ahead spans 28°, far wider than
  ±8° (0245);
- the range / 80 m, and the products of all of them with it (a far return spreads over fewer
  bins).
The windows are set in metres and degrees, so the same code reads the demo's and K-RADAR's full
geometry. The dB figures need the dB of one unit of the power map (`db_per_unit`, which `detect`
records in the model): the rows' z-scores times their standard deviation are dB over their mean.
"""
from __future__ import annotations

import math

from stages.detection.head import SCALES
from stages.kradar.elevation import MAPS

VEHICLES = ("Sedan", "Bus or Truck")
RANGE_M, AZIMUTH_DEG = 11.0, 8.0     # half-extents of the counting window
CROSS_M = 3.0                        # half-width across the line of sight of the lane window
LEVELS = (1.0, 2.0, 3.0)             # the z-scores counted above
MIN_OBJECTS = 5                      # of each class, to fit at all
L2 = 1e-3                            # on the standardised features' weights
THRESHOLDS = tuple(0.5 * i for i in range(9))    # the val grid of logit thresholds
N_BASE = 1 + len(LEVELS) + 2 + len(LEVELS)       # peak, counts; return dB, peak dB; lane counts
N_FEATURES = 2 * N_BASE + 1                      # ... ; range; their products with it


def window_bins(axes: tuple) -> tuple[int, int]:
    """(range, azimuth) half-widths in bins of the counting window at the bins `axes`."""
    steps = [abs(float(a[1]) - float(a[0])) if len(a) > 1 else math.inf for a in axes]
    return tuple(max(1, round(half / step)) if math.isfinite(step) else 0
                 for half, step in zip((RANGE_M, AZIMUTH_DEG), steps))


def lane_bins(axes: tuple):
    """(h,) the azimuth half-width in bins, at each range row of the bins `axes`, of a window
    ±`CROSS_M` across the line of sight (at least 1 bin, at most half the azimuth bins)."""
    import numpy as np

    r_axis, a_axis = (np.asarray(a, np.float64) for a in axes)
    step = abs(a_axis[1] - a_axis[0]) if len(a_axis) > 1 else math.inf
    half = np.degrees(np.arctan2(CROSS_M, np.maximum(r_axis, 1.0))) / step
    return np.clip(np.round(half), 1, max(1, len(a_axis) // 2)).astype(np.int64)


def feature_maps(z, axes: tuple, db_rows):
    """(N, N_FEATURES, h, w) the features at every bin of the frames' row z-scores `z` (N, h, w);
    `db_rows` (h,): the dB of one z of each row (its standard deviation in dB)."""
    import torch
    import torch.nn.functional as F

    x = torch.as_tensor(z, dtype=torch.float32)[:, None]
    kr, ka = window_bins(axes)
    size = (2 * kr + 1, 2 * ka + 1)

    def window_sum(v):          # count_include_pad: the sum over the in-frame bins
        return F.avg_pool2d(v, size, stride=1, padding=(kr, ka), count_include_pad=True) * (
            size[0] * size[1])

    base = [F.max_pool2d(x, 3, stride=1, padding=1)]
    base += [torch.log1p(window_sum((x > level).float())) for level in LEVELS]
    rel_db = x.double() * torch.as_tensor(db_rows, dtype=torch.float64)[None, None, :, None]
    base.append((10 * torch.log10(window_sum(torch.pow(10.0, rel_db / 10)))).float())
    base.append(F.max_pool2d(rel_db, 3, stride=1, padding=1).float())
    lanes = lane_bins(axes)
    base += [torch.log1p(_lane_sum((x > level).float(), kr, lanes)) for level in LEVELS]
    rng = torch.as_tensor(axes[0], dtype=torch.float32)[None, None, :, None] / SCALES["range_m"]
    rng = rng.expand_as(x)
    return torch.cat(base + [rng] + [b * rng for b in base], dim=1)


def _lane_sum(v, kr: int, half):
    """(N, 1, h, w): the sum of `v` (N, 1, h, w) over ±`kr` rows and, at a centre of row i, ±
    `half[i]` azimuth bins (clipped to the frame)."""
    import torch
    import torch.nn.functional as F

    h, w = v.shape[2:]
    rows = F.avg_pool2d(v, (2 * kr + 1, 1), stride=1, padding=(kr, 0),
                        count_include_pad=True) * (2 * kr + 1)
    cum = F.pad(rows.cumsum(3), (1, 0))                                  # (N, 1, h, w + 1)
    a = torch.arange(w)[None, :]
    k = torch.as_tensor(half)[:, None]
    hi, lo = (a + k + 1).clamp(0, w), (a - k).clamp(0, w)               # (h, w)
    idx = lambda i: i.expand(v.shape[0], 1, h, w)                        # noqa: E731
    return cum.gather(3, idx(hi)) - cum.gather(3, idx(lo))


def features_at(z, axes: tuple, frames, range_m, azimuth_deg, db_rows, chunk: int = 64,
                elevation=None):
    """(n, N_FEATURES) numpy: the features of frame `frames[i]` of the row z-scores `z` (N, h, w) at
    the bin nearest (`range_m[i]`, `azimuth_deg[i]`), for n objects (three equal-length
    sequences); `db_rows` as `feature_maps` takes it. The feature maps are built `chunk` frames at a time: at K-RADAR's full
    geometry a frame's nine maps take 1 MB. `elevation` (`elevation[f]`: frame f's (M, h, w)
    maps, `stages.kradar.elevation`; decision 0253) appends the M maps at the bin and their
    products with the range: N_FEATURES + 2 M columns."""
    import numpy as np

    r_axis, a_axis = (np.asarray(a, np.float64) for a in axes)
    frames = np.asarray(frames, np.int64).reshape(-1)
    ri = np.abs(np.asarray(range_m, np.float64).reshape(-1, 1) - r_axis).argmin(1)
    ai = np.abs(np.asarray(azimuth_deg, np.float64).reshape(-1, 1) - a_axis).argmin(1)
    out = np.zeros((len(frames), N_FEATURES))
    for lo in np.unique(frames // chunk) * chunk:
        here = (frames >= lo) & (frames < lo + chunk)
        maps = feature_maps(z[lo:lo + chunk], axes, db_rows).numpy()
        out[here] = maps[frames[here] - lo, :, ri[here], ai[here]]
    if elevation is None:
        return out
    height = np.zeros((len(frames), len(MAPS)))
    for f in np.unique(frames):
        here = frames == f
        height[here] = np.asarray(elevation[int(f)], np.float64)[:, ri[here], ai[here]].T
    return np.c_[out, height, height * out[:, [N_BASE]]]


def _auc(score, label) -> float:
    import numpy as np
    from scipy.stats import rankdata

    label = np.asarray(label, bool)
    n1, n0 = int(label.sum()), int((~label).sum())
    if not n1 or not n0:
        return float("nan")
    return float((rankdata(score)[label].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def fit(features, is_truck) -> dict | None:
    """The classifier fitted on `features` (n, N_FEATURES) of GT sedans and trucks (`is_truck`, n):
    {mean, std, weights, bias, n_sedan, n_truck, train_auc}, each class weighted by the other's
    count (so logit 0 is an even call whatever the train mix); None with fewer than
    `MIN_OBJECTS` of either class."""
    import numpy as np
    from scipy.optimize import minimize

    x = np.asarray(features, np.float64)
    y = np.asarray(is_truck, bool)
    n_truck, n_sedan = int(y.sum()), int((~y).sum())
    if min(n_truck, n_sedan) < MIN_OBJECTS:
        return None
    mean, std = x.mean(0), x.std(0)
    std[std < 1e-9] = 1.0
    xs = np.c_[np.ones(len(x)), (x - mean) / std]
    sw = np.where(y, n_sedan / n_truck, 1.0)
    sw /= sw.sum()
    yf = y.astype(np.float64)

    def loss(w):
        logit = xs @ w
        p = 0.5 * (1 + np.tanh(logit / 2))                      # a stable sigmoid
        value = (sw * (np.logaddexp(0, logit) - yf * logit)).sum() + L2 * (w[1:] ** 2).sum()
        grad = xs.T @ (sw * (p - yf))
        grad[1:] += 2 * L2 * w[1:]
        return value, grad

    w = minimize(loss, np.zeros(xs.shape[1]), jac=True, method="L-BFGS-B").x
    return {"mean": mean.tolist(), "std": std.tolist(), "weights": w[1:].tolist(),
            "bias": float(w[0]), "n_sedan": n_sedan, "n_truck": n_truck,
            "train_auc": round(_auc(xs @ w, y), 4)}


def logits(model: dict, features):
    """(n,) the classifier's Bus-or-Truck-vs-Sedan logits for `features` (n, N_FEATURES)."""
    import numpy as np

    x = np.asarray(features, np.float64)
    if x.shape[-1] != len(model["weights"]):
        raise ValueError(f"the truck classifier has {len(model['weights'])} weights for "
                         f"{x.shape[-1]} features: it was fitted by an older `detect`; rerun "
                         f"`pipeline run --until detect`")
    x = (x - np.asarray(model["mean"])) / np.asarray(model["std"])
    return x @ np.asarray(model["weights"]) + model["bias"]


def auc(model: dict, features, is_truck) -> float:
    """ROC AUC of the classifier's logits for `features` of GT sedans and trucks."""
    return _auc(logits(model, features), is_truck)


def db_rows(row_stats, db_per_unit: float):
    """(h,) the dB of one row z-score of each range row: the rows' standard deviation
    (`row_stats` (2, h), in the power map's units) times the dB of one unit."""
    import numpy as np

    return np.asarray(row_stats, np.float64)[1] * db_per_unit


def vehicle_logits(model: dict, dets: list[list[dict]], z, axes: tuple, rows_db,
                   elevation=None) -> list[list]:
    """Per frame, per detection: the logit of each detection the head calls Sedan or Bus or
    Truck at its (range, azimuth) in the frames' row z-scores `z` (N, h, w) (`rows_db`: as
    `db_rows` gives it; `elevation`: the frames' elevation maps, as `features_at` takes them),
    None for the other classes."""
    where = [(f, i) for f, d in enumerate(dets) for i, b in enumerate(d)
             if b["class"] in VEHICLES]
    out: list[list] = [[None] * len(d) for d in dets]
    if where:
        x = features_at(z, axes, [f for f, _ in where],
                        [dets[f][i]["range_m"] for f, i in where],
                        [dets[f][i]["azimuth_deg"] for f, i in where], rows_db,
                        elevation=elevation)
        for (f, i), v in zip(where, logits(model, x).tolist()):
            out[f][i] = v
    return out


def relabel(dets: list[list[dict]], frame_logits: list[list], threshold: float | None,
            sizes: dict | None = None):
    """`dets` with each Sedan or Bus or Truck detection called Bus or Truck when its logit
    exceeds `threshold`, else Sedan; None: the head's classes, unchanged. The score stays the
    head's (its confidence that a vehicle is there). A detection whose class changes takes the
    new class's (length, width) from `sizes` (class -> [l, w] m, the train objects' medians;
    `class_sizes`): the head sized it as the class it called it."""
    if threshold is None:
        return dets

    def redecided(b: dict, v: float) -> dict:
        cls = VEHICLES[v > threshold]
        if cls == b["class"]:
            return b
        l, w = (sizes or {}).get(cls, (b.get("l"), b.get("w")))
        return {**b, "class": cls, "l": l, "w": w}

    return [[redecided(b, v) if v is not None else b for b, v in zip(d, lg)]
            for d, lg in zip(dets, frame_logits)]


def class_sizes(classes, lengths, widths) -> dict:
    """{vehicle class: [median length, median width] (m)} of the objects of each vehicle class
    (`classes`, `lengths`, `widths`: one entry per object)."""
    import numpy as np

    c, l, w = (np.asarray(a) for a in (classes, lengths, widths))
    return {v: [round(float(np.median(l[c == v])), 3), round(float(np.median(w[c == v])), 3)]
            for v in VEHICLES if (c == v).any()}
