"""How far up the return at each range x azimuth bin reaches: summary maps of the tesseract's
elevation axis, which the 5-channel map (the maximum over elevation) drops (decision 0253).

A truck stands 3.2 m, a sedan 1.5 m: the elevation axis of a 4D radar sees the difference. At
each bin the elevation profile is, per elevation bin, the strongest Doppler-summed power of the
3 x 3 range x azimuth bins around it (an object's return spreads over its neighbours). From it:
- `top`: the highest elevation angle within `WITHIN_DB` of the profile's peak (degrees, up positive);
- `n_within`: how many elevation bins lie within `WITHIN_DB` of the peak;
- `peak`: the elevation angle of the peak.
`project.elevation_maps` writes them beside the radar channels and the truck classifier reads
them (`stages.detection.extent.features_at`); `bench/truck_elevation.py` measures what they add
on train folds.
"""
from __future__ import annotations

MAPS = ("top", "n_within", "peak")
WITHIN_DB = 10.0
WINDOW = 3          # range x azimuth bins of the window the profile is the maximum of


def elevation_maps(power_rea, elevation_deg, within_db: float = WITHIN_DB):
    """(len(MAPS), R, A) float32 from the Doppler-summed power `power_rea` (range, elevation,
    azimuth; linear units) whose elevation bins look at `elevation_deg` (physical degrees)."""
    import numpy as np
    from numpy.lib.stride_tricks import sliding_window_view

    p = np.asarray(power_rea, np.float64)
    el = np.asarray(elevation_deg, np.float64)
    if p.ndim != 3 or p.shape[1] != len(el):
        raise ValueError(f"elevation_maps: power of shape {p.shape} for {len(el)} elevation "
                         f"bins: expected (range, elevation, azimuth)")
    h = WINDOW // 2
    padded = np.pad(p, ((h, h), (0, 0), (h, h)), constant_values=-np.inf)   # clipped, not wrapped
    profile = sliding_window_view(padded, (WINDOW, WINDOW), axis=(0, 2)).max(axis=(-2, -1))
    db = 10 * np.log10(np.maximum(profile, 1e-30))                          # (R, E, A)
    within = db > db.max(axis=1, keepdims=True) - within_db
    top = np.where(within, el[None, :, None], -np.inf).max(axis=1)
    peak = el[np.argmax(profile, axis=1)]
    return np.stack([top, within.sum(axis=1), peak]).astype(np.float32)
