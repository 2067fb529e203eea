"""`suppress`: greedy same-class suppression of detections by BEV centre distance."""
from __future__ import annotations

from stages.detection.head import suppress


def _det(cls, score, x, y):
    return {"class": cls, "score": score, "x": x, "y": y}


def test_a_weaker_neighbour_of_the_same_class_is_dropped():
    dets = [_det("Sedan", 0.5, 10.0, 1.0), _det("Sedan", 0.9, 10.5, 1.0),
            _det("Bus or Truck", 0.4, 10.2, 1.0), _det("Sedan", 0.3, 20.0, 1.0)]
    kept = suppress(dets, 2.0)
    assert [(d["class"], d["score"]) for d in kept] == [
        ("Sedan", 0.9), ("Bus or Truck", 0.4), ("Sedan", 0.3)]       # by descending score


def test_the_radius_decides():
    dets = [_det("Sedan", 0.9, 0.0, 0.0), _det("Sedan", 0.8, 3.0, 4.0)]      # 5 m apart
    assert len(suppress(dets, 4.9)) == 2
    assert len(suppress(dets, 5.1)) == 1


# ---------------------------------------------------------------- suppress_overlaps (box IoU)
def _box(cls, score, x, y, l, w, heading=0.0):
    return {"class": cls, "score": score, "x": x, "y": y, "l": l, "w": w, "heading_deg": heading}


def test_a_truck_written_twice_is_written_once():
    from stages.detection.rule import suppress_overlaps

    # a 10 m truck's two detections 4 m apart along its length: IoU 6/14 = 0.43, beyond a 3 m
    # centre radius; a sedan beside it in the next lane does not touch it
    dets = [_box("Bus or Truck", 0.7, 20.0, 0.0, 10.0, 2.5),
            _box("Bus or Truck", 0.8, 24.0, 0.0, 10.0, 2.5),
            _box("Sedan", 0.6, 22.0, 3.5, 4.6, 1.9)]
    assert len(suppress(dets, 3.0)) == 3
    kept = suppress_overlaps(dets, 0.1)
    assert [(d["class"], d["score"]) for d in kept] == [("Bus or Truck", 0.8), ("Sedan", 0.6)]


def test_overlap_suppression_crosses_classes_and_the_iou_decides():
    from stages.detection.metrics import bev_iou
    from stages.detection.rule import suppress_overlaps

    truck = _box("Bus or Truck", 0.9, 20.0, 0.0, 10.0, 2.5)
    sedan = _box("Sedan", 0.5, 23.0, 0.5, 4.6, 1.9, heading=20.0)   # on the truck's box
    iou = bev_iou(*[(d["x"], d["y"], d["l"], d["w"], d["heading_deg"]) for d in (truck, sedan)])
    assert 0.1 < iou < 0.5
    assert suppress_overlaps([sedan, truck], iou - 1e-6) == [truck]
    assert suppress_overlaps([sedan, truck], iou + 1e-6) == [truck, sedan]


def test_the_rule_applies_overlap_suppression_only_when_set():
    from stages.detection.rule import Rule

    raw = [[_box("Bus or Truck", 0.8, 24.0, 0.0, 10.0, 2.5),
            _box("Bus or Truck", 0.7, 20.0, 0.0, 10.0, 2.5)]]
    assert len(Rule(0.5, {}, None, 3.0).detections(raw, [[]])[0]) == 2
    assert len(Rule(0.5, {}, None, 3.0, None, 0.1).detections(raw, [[]])[0]) == 1
