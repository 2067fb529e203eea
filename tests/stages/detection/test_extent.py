"""The Sedan-vs-Bus-or-Truck classifier on the return's size and strength (decisions 0228, 0245):
its windows follow the geometry, it learns a long bright return from a short faint one, and
relabelling touches the two vehicle classes only."""
from __future__ import annotations

import numpy as np
import pytest

from stages.detection import extent

DEMO_AXES = (np.arange(64) * 1.85 + 0.9, np.linspace(53, -53, 27))        # 1.85 m, 4.08°
DB = np.full(64, 2.0)                              # each row: one z is 2 dB


def _frames(n: int, seed: int = 0):
    """`n` frames of row z-scores (noise) with one object each: a truck (every other frame) is a
    z ≈ 4 streak 10 m along range, a sedan one z ≈ 2.5 bin. (z, [(range, azimuth, is_truck)])."""
    rng = np.random.default_rng(seed)
    z = rng.normal(0, 1, (n, 64, 27)).astype(np.float32)
    objects = []
    for i in range(n):
        ri, ai, truck = int(rng.integers(5, 50)), int(rng.integers(3, 24)), i % 2 == 0
        if truck:
            z[i, ri:ri + 6, ai] += 4.0 + rng.normal(0, 0.3, 6)
        else:
            z[i, ri, ai] += 2.5
        objects.append((DEMO_AXES[0][ri], DEMO_AXES[1][ai], truck))
    return z, objects


def _features(z, objects):
    return extent.features_at(z, DEMO_AXES, range(len(objects)), [r for r, _, _ in objects],
                              [a for _, a, _ in objects], DB, chunk=7)   # chunks: any size


def test_the_window_is_set_in_metres_and_degrees():
    assert extent.window_bins(DEMO_AXES) == (6, 2)
    full = (np.arange(256) * 0.46, np.linspace(53, -53, 107))             # K-RADAR's bins
    assert extent.window_bins(full) == (24, 8)
    # the lane window: ±3 m across the line of sight, so wide near and one bin far away
    lanes = extent.lane_bins(DEMO_AXES)
    assert lanes[1] == round(np.degrees(np.arctan2(3, DEMO_AXES[0][1])) / (106 / 26))  # 2.75 m
    assert lanes[1] == 12 and lanes[-1] == 1 and (np.diff(lanes) <= 0).all()
    assert extent.lane_bins(full)[0] == 53                   # under 1 m: half the bins at most


def test_features_count_the_bins_of_a_long_return():
    z = np.zeros((1, 64, 27), np.float32)
    z[0, 10:16, 5] = 4.0                           # 6 bins above 3, around bin (12, 5)
    f = extent.features_at(z, DEMO_AXES, [0],
                           [DEMO_AXES[0][12]], [DEMO_AXES[1][5]], DB)[0]
    assert f.shape == (extent.N_FEATURES,) == (19,)
    assert f[0] == pytest.approx(4.0)                              # strongest of 3 x 3
    assert f[1:4] == pytest.approx([np.log1p(6)] * 3)             # above 1, 2 and 3
    # the return: 6 bins at 8 dB, the window's other 13 x 5 - 6 at 0 dB (one unit each)
    assert f[4] == pytest.approx(10 * np.log10(6 * 10 ** 0.8 + 13 * 5 - 6), rel=1e-6)
    assert f[5] == pytest.approx(8.0)                              # strongest bin, dB
    assert f[6:9] == pytest.approx([np.log1p(6)] * 3)             # the lane window holds them
    assert f[9] == pytest.approx(DEMO_AXES[0][12] / 80)
    assert f[10] == pytest.approx(4.0 * f[9])
    assert f[15] == pytest.approx(8.0 * f[9])


def test_the_lane_window_is_wide_near_and_narrow_far():
    """A return 5 bins (20°) either side of the line of sight: inside the lane window at 5.5 m
    (±3 m is ±28°), outside the fixed ±8° one; at 60 m only the lane's one bin sees it."""
    z = np.zeros((2, 64, 27), np.float32)
    near, far = 2, 32                                             # 4.6 m and 60.1 m
    z[0, near, [8, 18]] = 4.0
    z[1, far, [8, 18]] = 4.0
    f = extent.features_at(z, DEMO_AXES, [0, 1], DEMO_AXES[0][[near, far]], [0.0, 0.0], DB)
    assert f[:, 1].tolist() == [0.0, 0.0]                         # ±2 bins: neither
    assert f[0, 6] == pytest.approx(np.log1p(2)) and f[1, 6] == 0.0


def test_a_model_of_other_features_is_refused():
    z, objects = _frames(40)
    model = extent.fit(_features(z, objects), [t for *_, t in objects])
    old = {**model, "weights": model["weights"][:9], "mean": model["mean"][:9],
           "std": model["std"][:9]}
    with pytest.raises(ValueError, match="older `detect`"):
        extent.logits(old, _features(z, objects))


def test_fit_separates_trucks_from_sedans_on_unseen_frames():
    z, objects = _frames(200)
    model = extent.fit(_features(z, objects), [t for *_, t in objects])
    assert model["n_truck"] == 100 and model["n_sedan"] == 100
    assert model["train_auc"] > 0.98
    z2, objects2 = _frames(100, seed=1)
    assert extent.auc(model, _features(z2, objects2), [t for *_, t in objects2]) > 0.95


def test_fit_needs_both_classes():
    z, objects = _frames(40)
    sedans = [i for i, (*_, t) in enumerate(objects) if not t]
    x = _features(z, objects)
    assert extent.fit(x[sedans], [False] * len(sedans)) is None
    few = sedans + [0, 2, 4, 6]                                  # four trucks: below the floor
    assert extent.fit(x[few], [objects[i][2] for i in few]) is None


def test_relabel_redecides_the_two_vehicle_classes_only():
    z, objects = _frames(200)
    model = extent.fit(_features(z, objects), [t for *_, t in objects])
    (r0, a0, truck0), (r1, a1, truck1) = objects[:2]
    assert truck0 and not truck1
    dets = [[{"class": "Sedan", "range_m": r0, "azimuth_deg": a0, "score": 0.9},
             {"class": "Pedestrian", "range_m": r0, "azimuth_deg": a0, "score": 0.5}],
            [{"class": "Bus or Truck", "range_m": r1, "azimuth_deg": a1, "score": 0.8}]]
    lg = extent.vehicle_logits(model, dets, z[:2], DEMO_AXES, DB)
    assert lg[0][1] is None and lg[0][0] > 0 > lg[1][0]
    assert extent.relabel(dets, lg, None) is dets                 # None: the head's classes
    out = extent.relabel(dets, lg, 0.0)
    assert [b["class"] for b in out[0]] == ["Bus or Truck", "Pedestrian"]
    assert out[1][0]["class"] == "Sedan"
    assert out[0][0]["score"] == 0.9 and dets[0][0]["class"] == "Sedan"   # a copy, score kept
    assert "l" not in out[0][0] or out[0][0]["l"] is None          # no sizes: none invented
    sized = extent.relabel(dets, lg, 0.0, {"Bus or Truck": [10.0, 2.5], "Sedan": [4.6, 1.9]})
    assert (sized[0][0]["l"], sized[0][0]["w"]) == (10.0, 2.5)     # called a truck: its size
    assert (sized[1][0]["l"], sized[1][0]["w"]) == (4.6, 1.9)
    same = extent.relabel(dets, lg, lg[1][0] - 1, {"Bus or Truck": [10.0, 2.5]})
    assert same[1][0] is dets[1][0]                                # class kept: box kept
    high = extent.relabel(dets, lg, lg[0][0] + 1)                 # above every logit: Sedan
    assert [b["class"] for d in high for b in d] == ["Sedan", "Pedestrian", "Sedan"]


def test_class_sizes_are_the_medians_per_vehicle_class():
    sizes = extent.class_sizes(["Sedan", "Sedan", "Sedan", "Bus or Truck", "Pedestrian"],
                               [4.0, 5.0, 4.4, 10.0, 0.5], [1.8, 2.0, 1.9, 2.5, 0.5])
    assert sizes == {"Sedan": [4.4, 1.9], "Bus or Truck": [10.0, 2.5]}


def test_features_do_not_depend_on_the_chunk():
    z, objects = _frames(20, seed=3)
    frames = [i for i in range(20) for _ in range(2)]
    rng = [objects[i][0] for i in frames]
    az = [objects[i][1] - 4.0 * (k % 2) for k, i in enumerate(frames)]
    whole = extent.features_at(z, DEMO_AXES, frames, rng, az, DB)
    assert whole.shape == (40, extent.N_FEATURES)
    assert np.array_equal(whole, extent.features_at(z, DEMO_AXES, frames, rng, az, DB, chunk=3))
    assert extent.features_at(z, DEMO_AXES, [], [], [], DB).shape == (0, extent.N_FEATURES)


def test_detect_predict_reads_power_in_db_and_refuses_a_classifier_without_its_scale():
    """`rule.truck_logits` turns the frames' power into the row z-scores and dB the classifier
    was fitted on (its `row_stats`, `db_per_unit`). A classifier fitted before the dB features
    (decision 0245) has no `db_per_unit`: it is refused by name, with the command that mends it."""
    import torch

    from stages.detection import rule

    z, objects = _frames(120)
    model = extent.fit(_features(z, objects), [t for *_, t in objects])
    mean, std = np.full(64, 10.0), np.full(64, 4.0)
    power = torch.tensor(z * std[None, :, None] + mean[None, :, None])
    model = {**model, "row_stats": [mean.tolist(), std.tolist()], "db_per_unit": 0.5}  # 2 dB/z
    dets = [[{"class": "Sedan", "range_m": r, "azimuth_deg": a},
             {"class": "Pedestrian", "range_m": r, "azimuth_deg": a}] for r, a, _ in objects]
    got = rule.truck_logits(model, dets, power, DEMO_AXES)
    want = extent.vehicle_logits(model, dets, torch.tensor(z), DEMO_AXES, DB)
    assert np.allclose([f[0] for f in got], [f[0] for f in want], atol=1e-4)
    assert all(f[1] is None for f in got)                       # not a vehicle: no logit
    truck = np.array([t for *_, t in objects])
    logit = np.array([f[0] for f in got])
    assert logit[truck].mean() > logit[~truck].mean() + 2       # it still tells them apart
    old = {k: v for k, v in model.items() if k != "db_per_unit"}
    with pytest.raises(ValueError, match="no db_per_unit.*pipeline run --until detect"):
        rule.truck_logits(old, dets, power, DEMO_AXES)


def test_elevation_maps_add_their_values_at_the_bin_and_their_products_with_range():
    from stages.kradar.elevation import MAPS

    axes = (np.arange(10) * 2.0, np.linspace(20, -20, 5))
    z = np.zeros((2, 10, 5), np.float32)
    maps = np.zeros((2, len(MAPS), 10, 5), np.float32)
    maps[1, :, 4, 2] = [18.0, 4.0, 6.0]
    plain = extent.features_at(z, axes, [1, 0], [8.2, 8.0], [0.5, 0.0], np.ones(10))
    both = extent.features_at(z, axes, [1, 0], [8.2, 8.0], [0.5, 0.0], np.ones(10),
                              elevation=maps)
    assert both.shape == (2, extent.N_FEATURES + 2 * len(MAPS))
    assert np.array_equal(both[:, :extent.N_FEATURES], plain)
    assert list(both[0, extent.N_FEATURES:extent.N_FEATURES + 3]) == [18.0, 4.0, 6.0]
    assert list(both[1, extent.N_FEATURES:]) == [0.0] * 6
    assert np.allclose(both[0, -3:], np.array([18.0, 4.0, 6.0]) * 8.0 / 80)


def test_a_classifier_of_elevation_refuses_a_project_without_it(tmp_path):
    """In `detect_predict` (`classifier_elevation`) and in Stage 2's token pass alike."""
    from detect_fixture import build_detect_fixture

    from stages.detection.rule import classifier_elevation
    from stages.detection.tokens import RadarWithElevation

    project = build_detect_fixture(tmp_path, elevation=False)["project"]
    assert classifier_elevation({"elevation": False}, {"project": project}, ["1/00000"]) is None
    with pytest.raises(ValueError, match="set project.elevation_maps: true"):
        classifier_elevation({"elevation": True}, {"project": project}, ["1/00000"])
    with pytest.raises(ValueError, match="set project.elevation_maps: true"):
        RadarWithElevation(None, project.path, ["3/00000"])
