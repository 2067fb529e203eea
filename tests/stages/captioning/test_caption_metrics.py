"""Metrics on hand-computed cases, GT against itself, and the bootstrap."""
from __future__ import annotations

import random

import numpy as np
import pytest

from stages.captioning import bootstrap, metrics, render
from stages.captioning.parse import ParsedObject as P
from stages.captioning.parse import parse
from stages.captioning.vocab import CLASS_WORDS


def J(cls, r, az):  # a JSON-style parsed object (degrees and sector)
    from stages.captioning.sectors import sector_of
    return P(cls, r, az, sector_of(az))


def test_hand_computed_frames():
    gt = [[J("sedan", 10, 0), J("sedan", 20, 10), J("pedestrian", 5, -20)],   # A
          [],                                                                # B: empty / empty
          [],                                                                # C: hallucination
          [J("sedan", 30, 0)]]                                               # D: parse failure
    pred = [[J("sedan", 12, 2), J("truck", 30, 0), J("sedan", 19, 6), J("sedan", 40, 0)],
            [], [J("sedan", 5, 0)], []]
    stats = metrics.frame_stats(gt, pred, failed=[False, False, False, True])
    m = metrics.summarise(stats)
    # A: sedan 2 GT vs 3 pred -> 2 TP; truck and pedestrian unmatched. C: 1 FP. D: 1 FN.
    assert m["precision"] == pytest.approx(2 / 5)
    assert m["recall"] == pytest.approx(2 / 4)
    assert m["f1"] == pytest.approx(2 * 2 / (5 + 4))
    # Hungarian on range pairs 12<->10 and 19<->20 (not 40): |2| + |1|
    assert m["range_mae"] == pytest.approx(1.5)
    assert m["azimuth_mae"] == pytest.approx((2 + 4) / 2)
    # az 2 and 0 are both "ahead"; az 6 is "ahead" but GT 10 is "slightly left"
    assert m["bearing_acc"] == pytest.approx(0.5)
    assert m["hallucination"] == pytest.approx(2 / 5)  # the truck (A) and the sedan (C)
    assert m["parse_failure_rate"] == pytest.approx(1 / 4)
    assert m["n_frames"] == 4
    per_frame = metrics.metrics_from_sums(stats)
    assert per_frame["f1"][0] == pytest.approx(4 / 7)
    assert np.isnan(per_frame["f1"][1])  # nothing to find, nothing predicted: undefined


def test_matched_pairs_are_the_pairs_the_metric_scores():
    """`matched_pairs` (what bench/detect.py breaks down) lists the pairs `frame_stats` sums."""
    gt = [[J("sedan", 10, 0), J("sedan", 20, 10), J("pedestrian", 5, -20)], [],
          [J("sedan", 30, 0)],
          [P("truck", 20, None, 3), P("truck", 40, None, 1)]]       # prose: sectors only
    pred = [[J("sedan", 12, 2), J("truck", 30, 0), J("sedan", 19, 6), J("sedan", 40, 0)],
            [J("sedan", 5, 0)], [J("sedan", 36, -3)],
            [P("truck", 21, None, 3), P("truck", 39, None, 2)]]
    pairs = metrics.matched_pairs(gt, pred)
    assert sorted(zip(pairs["frame"].tolist(), pairs["range_err"].tolist(),
                      np.nan_to_num(pairs["azimuth_err"], nan=-1).tolist(),
                      pairs["near"].tolist())) == [
        (0, 1.0, 4.0, True), (0, 2.0, 2.0, True), (2, 6.0, 3.0, False),   # 6 m: another object
        (3, 1.0, -1.0, False), (3, 1.0, -1.0, True)]   # no azimuth: near needs the same sector
    m = metrics.summarise(metrics.frame_stats(gt, pred))
    assert m["range_mae"] == pytest.approx(pairs["range_err"].mean())
    assert m["azimuth_mae"] == pytest.approx(np.nanmean(pairs["azimuth_err"]))
    assert m["near_share"] == pytest.approx(pairs["near"].mean())
    with pytest.raises(ValueError, match="prediction frames"):
        metrics.matched_pairs(gt, pred[:2])


def test_near_pairs_split_localisation_from_wrong_objects():
    # sedans: 10<->12 (2 m, 3 deg: near), 30<->45 (15 m: a missed object paired with another,
    # not near), truck 50<->52 at 9 deg (outside the azimuth gate)
    gt = [[J("sedan", 10, 0), J("sedan", 30, 5), J("truck", 50, 0)]]
    pred = [[J("sedan", 12, 3), J("sedan", 45, 5), J("truck", 52, 9)]]
    m = metrics.summarise(metrics.frame_stats(gt, pred))
    assert m["range_mae"] == pytest.approx((2 + 15 + 2) / 3)
    assert m["near_share"] == pytest.approx(1 / 3)
    assert (m["near_range_mae"], m["near_azimuth_mae"]) == (2.0, 3.0)
    # the gates are inclusive: 4 m and 8 deg exactly are near
    m = metrics.summarise(metrics.frame_stats([[J("sedan", 10, 0)]], [[J("sedan", 14, 8)]]))
    assert m["near_share"] == 1.0 and m["near_azimuth_mae"] == 8.0
    # prose (no azimuth): near = within 4 m and in the same sector; no near azimuth MAE
    gt = [[P("sedan", 10, None, 3), P("sedan", 30, None, 0)]]
    pred = [[P("sedan", 11, None, 3), P("sedan", 31, None, 1)]]
    m = metrics.summarise(metrics.frame_stats(gt, pred))
    assert m["near_share"] == 0.5 and m["near_range_mae"] == 1.0
    assert m["near_azimuth_mae"] is None
    # no pairs: undefined
    m = metrics.summarise(metrics.frame_stats([[J("sedan", 10, 0)]], [[]]))
    assert m["near_share"] is None and m["near_range_mae"] is None


def test_matching_is_on_range_first_then_azimuth():
    gt = [[J("sedan", 10, 40), J("sedan", 11, -40)]]
    pred = [[J("sedan", 10, -40), J("sedan", 11, 40)]]
    m = metrics.summarise(metrics.frame_stats(gt, pred))
    assert (m["range_mae"], m["azimuth_mae"]) == (0.0, 80.0)
    gt = [[J("sedan", 10, 0), J("sedan", 10, 40)]]
    pred = [[J("sedan", 10, 38), J("sedan", 10, 1)]]  # equal ranges: azimuth breaks the tie
    m = metrics.summarise(metrics.frame_stats(gt, pred))
    assert (m["range_mae"], m["azimuth_mae"]) == (0.0, 1.5)


def test_matching_is_class_gated_and_prose_has_no_azimuth():
    gt = [[P("sedan", 10, None, 3), P("truck", 50, None, 0)]]
    pred = [[P("truck", 11, None, 3), P("sedan", 49, None, 0)]]
    m = metrics.summarise(metrics.frame_stats(gt, pred))
    assert m["f1"] == 1.0 and m["range_mae"] == 39.0 and m["bearing_acc"] == 0.0
    assert m["azimuth_mae"] is None and m["hallucination"] == 0.0


def test_undefined_metrics_are_none():
    m = metrics.summarise(metrics.frame_stats([[], []], [[], []], [True, False]))
    assert m["precision"] is None and m["recall"] is None and m["f1"] is None
    assert m["range_mae"] is None and m["hallucination"] is None
    assert m["parse_failure_rate"] == 0.5
    m = metrics.summarise(metrics.frame_stats([[J("sedan", 5, 0)]], [[]]))
    assert m["recall"] == 0.0 and m["f1"] == 0.0 and m["precision"] is None


def _random_frames(rnd, n):
    return [[{"class": rnd.choice(sorted(CLASS_WORDS)), "range_m": rnd.uniform(0, 90),
              "azimuth_deg": rnd.uniform(-60, 60)} for _ in range(rnd.randint(0, 7))]
            for _ in range(n)]


@pytest.mark.parametrize("fmt", ["prose", "json"])
def test_gt_scored_against_itself_is_perfect(fmt):
    rnd = random.Random(7)
    texts = []
    for objs in _random_frames(rnd, 300):
        count, sel = render.select(objs, top_k=4)
        texts.append(render.prose(count, sel) if fmt == "prose" else
                     render.json_caption(count, sel))
    gt = [parse(t, fmt, 4).objects for t in texts]
    pred = [parse(t, fmt, 4).objects for t in texts]
    m = metrics.summarise(metrics.frame_stats(gt, pred, [False] * len(gt)))
    assert m["f1"] == m["precision"] == m["recall"] == m["bearing_acc"] == 1.0
    assert m["range_mae"] == 0.0 and m["hallucination"] == 0.0
    assert m["parse_failure_rate"] == 0.0
    assert m["azimuth_mae"] == (0.0 if fmt == "json" else None)


def test_groups_and_bootstrap():
    gt = [[J("sedan", 10, 0)]] * 6
    pred = [[J("sedan", 10, 0)], [J("sedan", 10, 0)], [], [J("truck", 9, 0)],
            [J("sedan", 13, 0)], [J("sedan", 10, 0)]]
    stats = metrics.frame_stats(gt, pred)
    seq = [1, 1, 1, 2, 2, 2]
    s = metrics.score_frames(stats, ["fog", "fog", "fog", "snow", "snow", "snow"], seq)
    assert s["per_weather"]["fog"]["recall"] == pytest.approx(2 / 3)
    assert s["per_sequence"]["2"]["hallucination"] == pytest.approx(1 / 3)
    weather = ["fog"] * 3 + ["snow"] * 3
    ci = bootstrap.bootstrap(stats, weather, seq, 400, seed=0)
    lo, hi = ci["recall"]
    assert lo <= s["overall"]["recall"] <= hi and lo < hi
    assert ci == bootstrap.bootstrap(stats, weather, seq, 400, seed=0)  # seeded: reproducible
    every = bootstrap.bootstrap_all(stats, weather, seq, 400, seed=0)
    assert every["overall"] == ci  # the same draws, summed over weathers
    assert every["resampling"]["unit"] == "sequence"
    assert every["resampling"]["sequences_per_weather"] == {"fog": 1, "snow": 1}
    # sequence 1 has no hallucinated object: resampling inside it can never produce one
    assert every["per_sequence"]["1"]["hallucination"] == [0.0, 0.0]
    assert every["per_weather"]["fog"]["hallucination"] == [0.0, 0.0]
    lo, hi = every["per_weather"]["snow"]["f1"]
    assert lo <= s["per_weather"]["snow"]["f1"] <= hi
    perfect = metrics.frame_stats(gt, gt)
    assert bootstrap.bootstrap(perfect, weather, seq, 50, 0)["f1"] == [1.0, 1.0]


def _rows(tp, n_gt):
    """Hand-built per-frame stats: tp of n_gt found, one prediction per found object."""
    s = np.zeros((len(tp), len(metrics.STATS)))
    c = {name: i for i, name in enumerate(metrics.STATS)}
    s[:, c["tp"]], s[:, c["n_pred"]], s[:, c["n_gt"]] = tp, tp, n_gt
    s[:, c["frames"]] = 1
    return s


def test_sequence_bootstrap_resamples_sequences():
    # Three fog sequences, each perfectly consistent inside (recall 1, 0, 1 on every frame):
    # resampling frames within sequences gives a zero-width interval; resampling sequences
    # must span the route-to-route difference.
    seq = np.repeat([38, 203, 204], 10)
    weather = ["fog"] * 30
    stats = _rows(np.repeat([1, 0, 1], 10), np.ones(30))
    within = bootstrap.stratum_replicates(stats, seq, 300, 0)
    frames_only = bootstrap.intervals(sum(within.values()), 0.95)["recall"]
    assert frames_only[0] == pytest.approx(frames_only[1])  # frames alone: no uncertainty
    ci = bootstrap.bootstrap(stats, weather, seq, 300, 0)["recall"]
    assert ci[0] <= 1 / 3 + 1e-9 and ci[1] == 1.0  # sequences: all-bad to all-good routes
    # Every replicate is a multiset of whole sequences: recall is k/3 for k good draws.
    reps = bootstrap.sequence_replicates(stats, weather, seq, 300, 0)["fog"]
    c = {name: i for i, name in enumerate(metrics.STATS)}
    assert np.allclose(reps[:, c["frames"]], 30)  # sizes kept
    assert set(np.round(reps[:, c["tp"]] / 10).astype(int)) <= {0, 1, 2, 3}
    assert len(set(np.round(reps[:, c["tp"]]).astype(int))) > 1


def test_sequence_bootstrap_stratifies_by_weather():
    # Weather strata keep their sequence count: normal always contributes its 2 sequences'
    # frames (20), fog its 1 (5); a replicate never swaps a fog route for a normal one.
    seq = np.repeat([1, 2, 3], [10, 10, 5])
    weather = np.repeat(["normal", "normal", "fog"], [10, 10, 5])
    stats = _rows(np.repeat([1, 1, 0], [10, 10, 5]), np.ones(25))
    reps = bootstrap.sequence_replicates(stats, weather, seq, 200, 1)
    c = {name: i for i, name in enumerate(metrics.STATS)}
    assert np.allclose(reps["normal"][:, c["frames"]], 20)
    assert np.allclose(reps["fog"][:, c["frames"]], 5)
    assert np.allclose(reps["fog"][:, c["tp"]], 0) and np.allclose(reps["normal"][:, c["tp"]], 20)
    with pytest.raises(ValueError, match="two weathers"):
        bootstrap.sequences_by_weather(["fog", "normal"], [1, 1])
