"""BEV AP on hand-built cases, and the rotated overlap against an independent estimate."""
from __future__ import annotations

import math

import numpy as np
import pytest

from stages.detection import metrics as m


def obj(x, y, l=4.0, w=2.0, heading=0.0, cls="Sedan", score=None):
    o = {"class": cls, "x": x, "y": y, "l": l, "w": w, "heading_deg": heading}
    if score is not None:
        o["score"] = score
    return o


def ap(gt, det, thr=0.5, cls="Sedan"):
    return m.average_precision(m.outcomes(gt, det, cls, thr))


def test_perfect_prediction_scores_one():
    gt = [[obj(10, 0), obj(20, 3, heading=30)], [obj(40, -5, cls="Bus or Truck", l=10, w=2.5)]]
    det = [[dict(o, score=0.9) for o in f] for f in gt]
    for thr in m.IOU_THRESHOLDS:
        assert ap(gt, det, thr) == pytest.approx(1.0)
        assert ap(gt, det, thr, "Bus or Truck") == pytest.approx(1.0)


def test_box_shifted_past_the_threshold_scores_zero():
    gt = [[obj(10, 0)]]
    # A 4 m box shifted 2 m along its length: IoU = 2 / 6 = 0.333 (>= 0.3, < 0.5).
    shifted = [[obj(12, 0, score=0.9)]]
    assert m.bev_iou([10, 0, 4, 2, 0], [12, 0, 4, 2, 0]) == pytest.approx(1 / 3)
    assert ap(gt, shifted, 0.5) == 0.0
    assert ap(gt, shifted, 0.3) == pytest.approx(1.0)
    assert ap(gt, [[obj(13, 0, score=0.9)]], 0.3) == 0.0      # IoU 0.2


def test_a_duplicate_is_a_false_positive():
    gt = [[obj(10, 0), obj(30, 0)]]
    det = [[obj(10, 0, score=0.9), obj(10.1, 0, score=0.8), obj(30, 0, score=0.7)]]
    o = m.outcomes(gt, det, "Sedan", 0.5)
    assert o.tp[np.argsort(-o.score)].tolist() == [True, False, True]
    # precision 1 up to recall 0.5, then 2/3 at recall 1: (20·1 + 20·2/3) / 40
    assert ap(gt, det) == pytest.approx((20 + 20 * 2 / 3) / 40)


def test_confidence_order_is_respected():
    gt = [[obj(10, 0), obj(30, 0)]]
    false_pos = obj(50, 10)
    good = [obj(10, 0, score=0.9), obj(30, 0, score=0.8)]
    assert ap(gt, [[*good, dict(false_pos, score=0.1)]]) == pytest.approx(1.0)
    # The same boxes with the false positive ranked first: precision 1/2, 2/3 -> envelope 2/3.
    assert ap(gt, [[*good, dict(false_pos, score=0.95)]]) == pytest.approx(2 / 3)


def test_class_and_region_filters():
    gt = [[obj(10, 0), obj(10, 20)]]                   # the second lies outside |y| <= 16
    det = [[obj(10, 0, score=0.9, cls="Bus or Truck"), obj(10, 20, score=0.8)]]
    assert ap(gt, det) is not None and ap(gt, det) == 0.0   # a truck never matches a sedan
    assert ap(gt, [[obj(10, 0, score=0.9)]]) == pytest.approx(1.0)
    assert ap([[obj(80, 0)]], [[obj(80, 0, score=0.9)]]) is None    # no GT in the region


def test_no_detections_is_zero_and_no_gt_is_undefined():
    assert ap([[obj(10, 0)]], [[]]) == 0.0
    assert ap([[]], [[obj(10, 0, score=0.5)]]) is None


def test_rotated_iou_known_cases():
    assert m.bev_iou([0, 0, 4, 2, 0], [0, 0, 4, 2, 180]) == pytest.approx(1.0)
    assert m.bev_iou([0, 0, 2, 2, 0], [0, 0, 2, 2, 90]) == pytest.approx(1.0)
    # A square and itself turned 45°: the overlap is a regular octagon of area 8(√2 − 1)
    # for side 2, so IoU = 8(√2−1) / (8 − 8(√2−1)).
    inter = 8 * (math.sqrt(2) - 1)
    assert m.bev_iou([0, 0, 2, 2, 0], [0, 0, 2, 2, 45]) == pytest.approx(inter / (8 - inter))
    assert m.bev_iou([0, 0, 4, 2, 0], [10, 0, 4, 2, 0]) == 0.0
    # A 4×2 box and the same box turned 90°: overlap 2×2 = 4, union 12.
    assert m.bev_iou([0, 0, 4, 2, 0], [0, 0, 4, 2, 90]) == pytest.approx(4 / 12)


def _monte_carlo_iou(a, b, rng, n=400_000):
    """Points uniform in a's box, tested against b by projection on b's axes: no polygons."""
    u = rng.uniform(-0.5, 0.5, (n, 2)) * [a[2], a[3]]
    ca, sa = math.cos(math.radians(a[4])), math.sin(math.radians(a[4]))
    px, py = a[0] + u[:, 0] * ca - u[:, 1] * sa, a[1] + u[:, 0] * sa + u[:, 1] * ca
    cb, sb = math.cos(math.radians(b[4])), math.sin(math.radians(b[4]))
    dx, dy = px - b[0], py - b[1]
    inside = (np.abs(dx * cb + dy * sb) <= b[2] / 2) & (np.abs(-dx * sb + dy * cb) <= b[3] / 2)
    inter = inside.mean() * a[2] * a[3]
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def test_rotated_iou_matches_monte_carlo():
    rng = np.random.default_rng(0)
    for _ in range(25):
        a = [0.0, 0.0, *rng.uniform(1, 6, 2), rng.uniform(-180, 180)]
        b = [*rng.uniform(-2, 2, 2), *rng.uniform(1, 6, 2), rng.uniform(-180, 180)]
        assert m.bev_iou(a, b) == pytest.approx(_monte_carlo_iou(a, b, rng), abs=0.01)
        assert m.bev_iou(a, b) == pytest.approx(m.bev_iou(b, a), abs=1e-9)


def test_evaluate_per_weather_and_bootstrap():
    gt = [[obj(10, 0)], [obj(20, 0)], [obj(30, 0, cls="Bus or Truck", l=10)], [obj(15, 2)]]
    det = [[obj(10, 0, score=0.9)], [obj(25, 0, score=0.8)],
           [obj(30, 0, cls="Bus or Truck", l=10, score=0.7)], [obj(15, 2, score=0.6)]]
    res = m.evaluate(gt, det, ["fog", "fog", "rain", "rain"], ["1", "1", "2", "2"],
                     n_boot=50, seed=0)
    assert res["per_weather"]["fog"]["Sedan@0.5"] == pytest.approx(0.5)
    assert res["per_weather"]["rain"]["Sedan@0.5"] == pytest.approx(1.0)
    assert res["per_weather"]["fog"]["Bus or Truck@0.5"] is None
    assert res["overall"]["mean@0.5"] == pytest.approx((res["overall"]["Sedan@0.5"] + 1.0) / 2)
    lo, hi = res["ci"]["overall"]["Sedan@0.5"]
    assert 0 <= lo <= res["overall"]["Sedan@0.5"] <= hi <= 1
    assert res["n_gt"] == {"Sedan": 3, "Bus or Truck": 1}
