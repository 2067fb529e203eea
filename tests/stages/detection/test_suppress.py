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
