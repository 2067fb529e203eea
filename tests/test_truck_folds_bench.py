"""bench/truck_folds.py's own measurements (decision 0243's addenda): the run along the line of
sight and the floor compensation at the sedans' slope."""
from __future__ import annotations

import numpy as np

from bench_module import load_bench


def test_los_run_counts_the_contiguous_range_bins_above_each_level():
    runs = load_bench("truck_folds").los_runs
    z = np.zeros((1, 10, 5))
    z[0, 3:8, 2] = 2.5          # 5 bins above 2 along the object's column
    z[0, 2, 1] = 1.5            # a neighbouring azimuth bin extends the z > 1 run by one
    z[0, 9, 2] = 3.0            # beyond a gap: not part of the run
    axes = (np.arange(10) * 2.0, np.arange(5) * 4.0 - 8.0)
    got = runs(z, axes, [0, 0], range_m=[10.0, 0.0], azimuth_deg=[0.0, 8.0])
    assert np.allclose(got[0], np.log1p([6, 5]))
    assert np.allclose(got[1], [0.0, 0.0])     # a bin at z 0: no run


def test_compensation_removes_the_sedans_floor_slope_and_keeps_the_products_in_step():
    from stages.detection.extent import N_BASE, N_FEATURES

    bench = load_bench("truck_folds")
    rng = np.random.default_rng(0)
    n = 400
    floor = rng.uniform(-2, 2, n)
    range_m = rng.uniform(5, 60, n)
    x = rng.normal(size=(n, N_FEATURES))
    x[:, N_BASE] = range_m / 80
    x[:, bench.RETURN_DB] = 20 - 2.0 * floor - 0.1 * range_m     # sedans fall 2 dB per floor dB
    x[:, bench.PEAK_DB] = 10 - 1.0 * floor
    out = bench.compensated(x, floor, range_m, np.ones(n, bool))
    # compensated: the return no longer follows the floor, and its product with range follows it
    assert abs(np.polyfit(floor, out[:, bench.RETURN_DB] + 0.1 * range_m, 1)[0]) < 1e-6
    assert abs(np.polyfit(floor, out[:, bench.PEAK_DB], 1)[0]) < 1e-6
    assert np.allclose(out[:, N_BASE + 1 + bench.RETURN_DB], out[:, bench.RETURN_DB] * x[:, N_BASE])
    others = [c for c in range(N_FEATURES) if c not in (bench.RETURN_DB, bench.PEAK_DB,
                                                      N_BASE + 1 + bench.RETURN_DB,
                                                      N_BASE + 1 + bench.PEAK_DB)]
    assert np.array_equal(out[:, others], x[:, others])
    assert not np.array_equal(out, x)
