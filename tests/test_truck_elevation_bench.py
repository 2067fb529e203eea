"""bench/truck_elevation.py's elevation profile at an object (decision 0253)."""
from __future__ import annotations

import numpy as np

from bench_module import load_bench

ELEVATION = np.array([18.0, 12.0, 6.0, 0.0, -6.0, -12.0])      # physical degrees, up first


def _frame(profile_db, at=(4, 3)):
    """(range 8, elevation 6, azimuth 6) linear power: noise 1e-6 and `profile_db` at `at`."""
    p = np.full((8, len(ELEVATION), 6), 1e-6)
    p[at[0], :, at[1]] = 10 ** (np.asarray(profile_db, float) / 10)
    return p


def test_a_tall_return_reaches_higher_and_spreads_wider_than_a_short_one():
    feats = load_bench("truck_elevation").elevation_features
    #                 18    12    6     0    -6   -12 deg
    tall = _frame([-8.0, -3.0, 0.0, -1.0, -12.0, -30.0])
    short = _frame([-40.0, -40.0, -20.0, 0.0, -4.0, -30.0])
    n6, n10, spread, peak, top, bottom = feats(tall, 4, 3, ELEVATION)
    assert (n6, n10, peak, top, bottom) == (3, 4, 6.0, 18.0, 0.0)
    s = feats(short, 4, 3, ELEVATION)
    assert (s[0], s[1], s[3], s[4], s[5]) == (2, 2, 0.0, 0.0, -6.0)
    assert spread > s[2] > 0


def test_the_profile_is_the_strongest_bin_of_the_window_around_the_object():
    feats = load_bench("truck_elevation").elevation_features
    p = _frame([-40.0, -40.0, -40.0, 0.0, -40.0, -40.0])
    p[5, 0, 4] = 1.0                 # a diagonal neighbour reaches 18 degrees at the peak's level
    p[7, 1, 3] = 1.0                 # two range bins away: outside the 3 x 3 window
    _, n10, _, _, top, bottom = feats(p, 4, 3, ELEVATION)
    assert (n10, top, bottom) == (2, 18.0, 0.0)
    # at the frame's edge the window is clipped, not wrapped
    assert feats(_frame([0.0, -40, -40, -40, -40, -40], at=(0, 0)), 0, 0, ELEVATION)[4] == 18.0


def test_the_maps_are_the_objects_profile_features_at_every_bin():
    from stages.kradar.elevation import MAPS, elevation_maps

    feats = load_bench("truck_elevation").elevation_features
    rng = np.random.default_rng(0)
    p = rng.exponential(size=(7, len(ELEVATION), 5)) * 10 ** rng.uniform(-3, 0, (7, 1, 5))
    maps = elevation_maps(p, ELEVATION)
    assert maps.shape == (len(MAPS), 7, 5) and maps.dtype == np.float32
    for r in range(7):
        for a in range(5):
            n6, n10, spread, peak, top, bottom = feats(p, r, a, ELEVATION)
            assert tuple(maps[:, r, a]) == (top, n10, peak)
