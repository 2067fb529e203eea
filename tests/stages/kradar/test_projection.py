"""Projection math on hand-made tensors (design.md §5)."""
from __future__ import annotations

import numpy as np
import pytest

from stages.kradar.geometry import GEOMETRIES
from stages.kradar.matfile import read_arrdrea
from stages.kradar.projection import channel_names, compensation, project

G = GEOMETRIES["test"]


def test_r4_uses_bin_centre_and_first_nonzero_for_zero_bin():
    comp = compensation(G)
    assert comp[0] == comp[1] == G.range_m[1] ** 4
    assert comp[5] == pytest.approx((5 * G.range_bin_m) ** 4)


def test_five_channels_by_hand():
    p = np.full((G.n_doppler, G.n_range, G.n_azimuth), 1e-3)
    r, a = 10, 3
    p[:, r, a] = 0.0
    p[2, r, a], p[5, r, a] = 3.0, 1.0  # power 3 at Doppler bin 2, 1 at bin 5
    out = project(p, G, 5)
    assert out.shape == (5, G.n_range, G.n_azimuth) and out.dtype == np.float32
    v = G.doppler_mps
    assert out[0, r, a] == pytest.approx(10 * np.log10(4.0 * (r * G.range_bin_m) ** 4), rel=1e-6)
    assert out[1, r, a] == pytest.approx((3 * v[2] + 1 * v[5]) / 4, rel=1e-6)
    assert out[2, r, a] == pytest.approx(v[2])
    assert out[3, r, a] == pytest.approx(G.range_m[r])
    assert out[4, r, a] == pytest.approx(G.azimuth_deg[a])
    assert out[4, 0, 0] == 53  # azimuth channel is physical (stored index 0 = left)
    # R^4: the same power one range doubling further is 12.04 dB more after compensation
    p2 = np.ones_like(p)
    out2 = project(p2, G, 5)
    assert out2[0, 8, 0] - out2[0, 4, 0] == pytest.approx(40 * np.log10(2), abs=1e-4)


def test_per_doppler_channels_and_zero_power():
    p = np.zeros((G.n_doppler, G.n_range, G.n_azimuth))
    p[1, 3, 2] = 10.0
    out = project(p, G, 66)
    names = channel_names(66, G)
    assert out.shape[0] == len(names) == G.n_doppler + 2
    assert out[1, 3, 2] == pytest.approx(10 * np.log10(10 * (3 * G.range_bin_m) ** 4), rel=1e-6)
    assert np.isfinite(out).all() and out[0, 3, 2] == -300  # floored, not -inf
    five = project(p, G, 5)
    assert five[1, 0, 0] == 0 and np.isfinite(five).all()
    with pytest.raises(ValueError, match="channels must be 5 or 66"):
        project(p, G, 7)


def test_full_geometry_five_channel_frame(full_tesseract):
    full = GEOMETRIES["full"]
    out = project(read_arrdrea(full_tesseract, reduce="max_elevation"), full, 5)
    assert out.shape == (5, 256, 107)
    assert out[2, 40, 5] == pytest.approx(full.doppler_mps[30])  # the planted target's Doppler
    assert np.argmax(out[0, 40]) == 5 and out[0, 40, 5] - out[0, 40, 4] > 20  # dB above noise
