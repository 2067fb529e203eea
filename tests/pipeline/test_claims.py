"""Claim verdicts: decided by CIs (never by point estimates) on hand-built per-frame counts."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import claims
from stages.captioning import bootstrap, metrics

C = {name: i for i, name in enumerate(metrics.STATS)}


def test_side_near_zero_and_combine():
    assert claims.side([0.01, 0.2]) == claims.REPRODUCED
    assert claims.side([-0.2, -0.01]) == claims.CONTRADICTED
    assert claims.side([-0.1, 0.1]) == claims.INCONCLUSIVE
    assert claims.side([-0.2, -0.01], above=False) == claims.REPRODUCED
    assert claims.side([0.5, 0.6], 0.44) == claims.REPRODUCED
    assert claims.side([0.3, 0.43], 0.44) == claims.CONTRADICTED
    assert claims.side(None) == claims.INCONCLUSIVE and claims.side([None, None]) == \
        claims.INCONCLUSIVE
    assert claims.near_zero([-0.02, 0.03]) == claims.REPRODUCED
    assert claims.near_zero([0.01, 0.2]) == claims.CONTRADICTED      # depends on the radar
    assert claims.near_zero([-0.04, 0.2]) == claims.INCONCLUSIVE
    R, X, I = claims.REPRODUCED, claims.CONTRADICTED, claims.INCONCLUSIVE
    assert claims.combine([R, R]) == R and claims.combine([R, I]) == I
    assert claims.combine([R, X, I]) == X and claims.combine([]) == I


def _frames(tmp_path, name, tp, n_gt, weather, seq, halluc=None):
    """A variant's frame_stats.npz: tp of n_gt found per frame, no false positives."""
    s = np.zeros((len(tp), len(metrics.STATS)))
    s[:, C["tp"]], s[:, C["n_gt"]], s[:, C["frames"]] = tp, n_gt, 1
    s[:, C["n_pred"]] = tp + (0 if halluc is None else halluc)
    s[:, C["halluc"]] = 0 if halluc is None else halluc
    path = tmp_path / f"{name}.npz"
    np.savez(path, stats=s, columns=np.array(metrics.STATS),
             frame_id=np.array([f"{q}/{i}" for i, q in enumerate(seq)]),
             seq=np.array([str(q) for q in seq]), weather=np.array(weather))
    scores = {"overall": metrics.summarise(s),
              "per_weather": metrics.by_group(s, weather),
              "ci": bootstrap.bootstrap_all(s, weather, seq, 300, 0)}
    return path, scores


def _world():
    seq = np.repeat([18, 201, 202, 38, 203, 204], 20)
    weather = np.repeat(["normal"] * 3 + ["fog"] * 3, 20)
    return seq, weather


def test_c2_follows_the_paired_ci(tmp_path):
    seq, weather = _world()
    rng = np.random.default_rng(0)
    n_gt = rng.integers(2, 5, len(seq))
    good = np.minimum(n_gt, rng.integers(1, 5, len(seq)))
    bad = np.maximum(good - 1, 0)                      # finds one object fewer every frame
    for radar, camera, verdict in ((good, bad, claims.REPRODUCED),
                                   (bad, good, claims.CONTRADICTED),
                                   (good, good, claims.INCONCLUSIVE)):
        p1, s1 = _frames(tmp_path, "radar", radar, n_gt, weather, seq)
        p2, s2 = _frames(tmp_path, "camera", camera, n_gt, weather, seq)
        ev = claims.Evidence({"5ch-json": s1, "camera": s2}, {"5ch-json": p1, "camera": p2},
                             n_boot=300)
        c = claims.c2(ev)
        assert c.verdict == verdict, (c.parts, verdict)
        assert c.parts[0].value == pytest.approx(s1["overall"]["f1"] - s2["overall"]["f1"])


def test_c1_needs_every_part_and_missing_variants_are_inconclusive(tmp_path):
    seq, weather = _world()
    n_gt = np.full(len(seq), 4)
    radar = np.full(len(seq), 3)                                   # F1 0.75 everywhere
    camera = np.where(weather == "fog", 0, 3)                      # collapses in fog...
    halluc = np.where(weather == "fog", 5, 0)                      # ...hallucinating
    p1, s1 = _frames(tmp_path, "radar", radar, n_gt, weather, seq)
    p2, s2 = _frames(tmp_path, "camera", camera, n_gt, weather, seq, halluc)
    ev = claims.Evidence({"5ch-json": s1, "camera": s2}, {"5ch-json": p1, "camera": p2},
                         n_boot=200)
    c = claims.c1(ev)
    by_test = {p.test: p.verdict for p in c.parts}
    assert by_test["5ch-json F1 in fog >= 0.44"] == claims.REPRODUCED
    assert by_test["camera hallucination in fog > 0.9"] == claims.REPRODUCED  # 5 of 5 false
    assert by_test["F1 5ch-json − camera in fog > 0"] == claims.REPRODUCED
    assert by_test["5ch-json F1 in normal >= 0.44"] == claims.REPRODUCED
    # light snow has no frames in this world: its parts are inconclusive, so C1 is too
    assert by_test["F1 5ch-json − camera in lightsnow > 0"] == claims.INCONCLUSIVE
    assert c.verdict == claims.INCONCLUSIVE
    # a radar at F1 0.25 in fog contradicts "radar stays >= 0.44", whatever else holds
    p3, s3 = _frames(tmp_path, "weak", np.where(weather == "fog", 1, 3), n_gt, weather, seq)
    weak = claims.Evidence({"5ch-json": s3, "camera": s2}, {"5ch-json": p3, "camera": p2},
                           n_boot=200)
    assert claims.c1(weak).verdict == claims.CONTRADICTED
    assert claims.c7(ev).verdict == claims.INCONCLUSIVE              # no noalign variant
    assert claims.c7(ev).parts[0].note == "not computed"


def test_c8_reads_the_heads_paired_differences():
    def d(diff, lo, hi):
        return {"diff": diff, "ci": [lo, hi], "level": 0.95, "p_better": 0.5}

    head = {"vs_model": d(0.2, 0.1, 0.3), "vs_prior": d(0.3, 0.2, 0.4),
            "vs_model_mae": {"range_mae": d(-8.0, -9.0, -7.0),
                             "azimuth_mae": d(0.5, -0.5, 1.5)}}
    c = claims.c8(claims.Evidence(scores={"5ch-json": {"head": head}}))
    verdicts = {p.test: p.verdict for p in c.parts}
    assert verdicts == {"F1 5ch-head − 5ch-json > 0": claims.REPRODUCED,
                        "F1 5ch-head − prior > 0": claims.REPRODUCED,
                        "range MAE 5ch-head − 5ch-json < 0": claims.REPRODUCED,
                        "azimuth MAE 5ch-head − 5ch-json < 0": claims.INCONCLUSIVE}
    assert c.verdict == claims.INCONCLUSIVE
    head["vs_model"] = d(-0.2, -0.3, -0.1)                 # the VLM reads more: contradicted
    assert claims.c8(claims.Evidence(scores={"5ch-json": {"head": head}})).verdict == \
        claims.CONTRADICTED
    edge = {**d(0.2, 0.01, 0.3), "edge": True, "ci_mc": [[-0.01, 0.03], [0.28, 0.32]]}
    at_edge = claims.c8(claims.Evidence(scores={"5ch-json": {"head": {"vs_prior": edge}}}))
    part = next(p for p in at_edge.parts if p.test == "F1 5ch-head − prior > 0")
    assert part.verdict == claims.INCONCLUSIVE and "at the edge" in part.note   # 0248
    none = claims.c8(claims.Evidence(scores={"5ch-json": {}}))
    assert none.verdict == claims.INCONCLUSIVE and "detect.enabled" in none.parts[0].note


def test_a_threshold_inside_a_bounds_monte_carlo_interval_decides_nothing(tmp_path):
    """C1 reads each weather's F1 CI against 0.44. When a bound's Monte-Carlo interval holds
    0.44, the part is inconclusive whichever side the bound fell on (decision 0248)."""
    seq, weather = _world()
    n_gt = np.full(len(seq), 4)
    tp = np.where(np.arange(len(seq)) % 5 < 3, 4, 0)       # F1 ≈ 0.75 in every weather
    p, s = _frames(tmp_path, "radar", tp, n_gt, weather, seq)
    pc, sc = _frames(tmp_path, "camera", tp, n_gt, weather, seq, halluc=np.full(len(seq), 40))
    ev = claims.Evidence({"5ch-json": s, "camera": sc}, {"5ch-json": p, "camera": pc},
                         n_boot=300)
    fog = next(x for x in claims.c1(ev).parts if x.test == "5ch-json F1 in fog >= 0.44")
    assert fog.verdict == claims.REPRODUCED and not fog.note
    lo, hi = s["ci"]["per_weather"]["fog"]["f1"]
    assert s["ci"]["mc"]["per_weather"]["fog"]["f1"][0][0] <= lo <= \
        s["ci"]["mc"]["per_weather"]["fog"]["f1"][0][1]
    s["ci"]["mc"]["per_weather"]["fog"]["f1"] = [[0.43, lo + 0.01], [hi - 0.01, hi + 0.01]]
    fog = next(x for x in claims.c1(ev).parts if x.test == "5ch-json F1 in fog >= 0.44")
    assert fog.verdict == claims.INCONCLUSIVE and "at the edge" in fog.note
