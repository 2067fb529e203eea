"""bench/range_error.py names what a model writes for each near truck (decision 0243)."""
from __future__ import annotations

from bench_module import load_bench
from stages.captioning.parse import ParsedObject as O


def test_near_truck_fates_count_what_lies_within_the_gate():
    fates = load_bench("range_error").near_truck_fates
    gt = [[O("truck", 10.0, 0.0), O("truck", 60.0, 0.0), O("sedan", 12.0, 5.0)],
          [O("truck", 8.0, -2.0)],
          [O("truck", 20.0, 3.0)]]
    pred = [[O("sedan", 11.0, -4.0), O("sedan", 9.5, 5.0), O("truck", 60.0, 0.0)],
            [O("truck", 8.5, -1.0), O("sedan", 30.0, -2.0)],   # the far sedan is outside
            [O("truck", 25.0, 3.0)]]                            # 5 m off: outside 4 m
    got = fates(gt, pred, near_m=25.0, gate_m=4.0, gate_deg=8.0)
    # the 60 m truck is not near; the sedan GT object is not a truck
    assert got == {"sedan+sedan": 1, "truck": 1, "missed": 1}
