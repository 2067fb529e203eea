"""Elevation projection of a tesseract into the encoder's input channels (design.md §5).

    P(d, r, a)   = max over elevation of the linear power
    C(d, r, a)   = P * R_r^4        R at the bin centre; the 0 m bin uses the first non-zero range
    5ch  = [10 log10 sum_d C, sum_d v_d P / sum_d P, v at argmax_d P, range m, azimuth deg]
    66ch = [10 log10 C(d) for each Doppler bin d, range m, azimuth deg]

Azimuth is physical (positive left) in the stored azimuth order; values are not normalised
(per-channel statistics over the train split live in the project artifact's stats.json).
"""
from __future__ import annotations

import numpy as np

from .geometry import Geometry

POWER_FLOOR = 1e-30  # linear power floor before log10, so a zero cell is finite (-300 dB)


def channel_names(channels: int, geometry: Geometry) -> list[str]:
    """Names of the input channels. `channels` is 5, or 66 for the per-Doppler input, which
    has n_doppler + 2 channels (66 at full geometry, fewer on the smaller grids)."""
    if channels == 5:
        return ["power_db", "doppler_mean_mps", "doppler_peak_mps", "range_m", "azimuth_deg"]
    if channels in (66, geometry.n_doppler + 2):
        return ([f"power_db_d{k:02d}" for k in range(geometry.n_doppler)]
                + ["range_m", "azimuth_deg"])
    raise ValueError(f"channels must be 5 or 66 (per-Doppler: {geometry.n_doppler + 2} at "
                     f"geometry {geometry.name!r}), not {channels}")


def compensation(geometry: Geometry) -> np.ndarray:
    """R^4 per range bin (float64); bin 0 (0 m) uses the first non-zero bin centre."""
    r = geometry.range_m.copy()
    r[0] = r[1]
    return r ** 4


def project(max_el: np.ndarray, geometry: Geometry, channels: int) -> np.ndarray:
    """(D, R, A) elevation maximum -> (n_channels, R, A) float32 (see `channel_names`)."""
    d, nr, na = max_el.shape
    expected = (geometry.n_doppler, geometry.n_range, geometry.n_azimuth)
    if (d, nr, na) != expected:
        raise ValueError(f"projected tesseract has shape {max_el.shape}, geometry "
                         f"{geometry.name!r} expects {expected}")
    n_out = len(channel_names(channels, geometry))
    comp = compensation(geometry)[None, :, None]
    out = np.empty((n_out, nr, na), np.float32)
    if channels == 5:
        total = max_el.sum(axis=0)
        v = geometry.doppler_mps[:, None, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = (v * max_el).sum(axis=0) / total
        out[0] = 10 * np.log10(np.maximum(total * comp[0], POWER_FLOOR))
        out[1] = np.where(total > 0, mean, 0.0)  # no power at all: call it zero velocity
        out[2] = geometry.doppler_mps[np.argmax(max_el, axis=0)]
    else:
        out[:d] = 10 * np.log10(np.maximum(max_el * comp, POWER_FLOOR))
    out[-2] = geometry.range_m[:, None]
    out[-1] = geometry.azimuth_deg[None, :]
    return out
