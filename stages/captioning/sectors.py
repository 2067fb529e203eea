"""The 7 equal bearing sectors over the radar FOV (design.md §5).

Azimuth is physical: positive left. Sector 0 is "far left" (+53°), sector 6 "far right" (−53°).
"""
from __future__ import annotations

import numpy as np

FOV_DEG = 53.0
N_SECTORS = 7
WIDTH_DEG = 2 * FOV_DEG / N_SECTORS  # ≈ 15.14°
NAMES: tuple[str, ...] = ("far left", "left", "slightly left", "ahead",
                          "slightly right", "right", "far right")
# How a prose caption says each sector ("a sedan slightly to the right at 13 m").
PHRASES: tuple[str, ...] = ("far to the left", "to the left", "slightly to the left", "ahead",
                            "slightly to the right", "to the right", "far to the right")


def sector_of(azimuth_deg):
    """Sector index of an azimuth (scalar or array); outside ±53° clips to the edge sector."""
    idx = np.floor((FOV_DEG - np.asarray(azimuth_deg, dtype=float)) / WIDTH_DEG)
    idx = np.clip(idx, 0, N_SECTORS - 1).astype(int)
    return int(idx) if idx.ndim == 0 else idx


def centre_of(sector: int) -> float:
    """Azimuth (deg) at the centre of a sector, for plotting prose predictions."""
    return FOV_DEG - (sector + 0.5) * WIDTH_DEG
