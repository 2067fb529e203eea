"""Tesseract geometries: bin counts, bin values and the camera of one eye.

"full" is K-RADAR exactly (kradar-format.md §3). "demo" and "test" are smaller grids with the
same axis semantics: range from 0 m to about 118 m, stored azimuth bins from -53 to +53 deg,
stored elevation bins from -18 to +18 deg, Doppler index n/2 = 0 with the same velocity span.

Sign convention (converted here, once): K-RADAR stores the *negated* angle, so stored azimuth
index 0 (bin value -53) looks 53 deg to the LEFT. `azimuth_deg` / `elevation_deg` are physical
angles (positive left / up) in the order of the stored axis.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

FULL_RANGE_BIN_M = 0.462890625
FULL_DOPPLER_BIN = 0.060393475572047  # presumably m/s (unconfirmed, kradar-format.md §3)

# Front camera of the devkit (resources/cam_calib/common/cam_front0.yml), 1280x720 per eye.
FRONT_FX, FRONT_FY, FRONT_CX, FRONT_CY = 567.72, 577.21, 628.72, 369.31
FRONT_W, FRONT_H = 1280, 720


@dataclass(frozen=True)
class Geometry:
    name: str
    n_doppler: int
    n_range: int
    n_elevation: int
    n_azimuth: int
    cam_scale: float  # eye size = (1280, 720) * cam_scale, intrinsics scaled alike

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(Doppler, range, elevation, azimuth): the MATLAB shape of `arrDREA`."""
        return (self.n_doppler, self.n_range, self.n_elevation, self.n_azimuth)

    @property
    def range_bin_m(self) -> float:
        return FULL_RANGE_BIN_M * 256 / self.n_range

    @property
    def doppler_bin_mps(self) -> float:
        return FULL_DOPPLER_BIN * 64 / self.n_doppler

    @cached_property
    def range_m(self) -> np.ndarray:
        """Bin-centre range in m; bin 0 is 0 m."""
        return np.arange(self.n_range) * self.range_bin_m

    @cached_property
    def azimuth_stored(self) -> np.ndarray:
        """K-RADAR's stored azimuth bin values (-53 ... +53, the negated physical angle)."""
        return _angle_bins(53, self.n_azimuth)

    @cached_property
    def elevation_stored(self) -> np.ndarray:
        return _angle_bins(18, self.n_elevation)

    @cached_property
    def azimuth_deg(self) -> np.ndarray:
        """Physical azimuth (positive left) of each stored azimuth index: +53 ... -53."""
        return -self.azimuth_stored

    @cached_property
    def elevation_deg(self) -> np.ndarray:
        """Physical elevation (positive up) of each stored elevation index: +18 ... -18."""
        return -self.elevation_stored

    @cached_property
    def doppler_mps(self) -> np.ndarray:
        return (np.arange(self.n_doppler) - self.n_doppler // 2) * self.doppler_bin_mps

    @property
    def cam_width(self) -> int:
        """Width of ONE eye; the stereo PNG is twice as wide."""
        return round(FRONT_W * self.cam_scale)

    @property
    def cam_height(self) -> int:
        return round(FRONT_H * self.cam_scale)

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) of the front eye at this image size."""
        s = self.cam_scale
        return FRONT_FX * s, FRONT_FY * s, FRONT_CX * s, FRONT_CY * s


def _angle_bins(limit: int, n: int) -> np.ndarray:
    if n == 2 * limit + 1:
        return np.arange(-limit, limit + 1, dtype=np.float64)  # K-RADAR's integer degrees
    return np.linspace(-limit, limit, n)


GEOMETRIES: dict[str, Geometry] = {
    "full": Geometry("full", 64, 256, 37, 107, cam_scale=1.0),
    # demo: small enough that 19 sequences x 40 frames simulate, ingest and project in about a
    # minute on 2 cores and a few hundred MB (decision 0021).
    "demo": Geometry("demo", 16, 64, 8, 27, cam_scale=0.25),
    "test": Geometry("test", 8, 32, 4, 15, cam_scale=0.1),
}


def geometry(name: str) -> Geometry:
    try:
        return GEOMETRIES[name]
    except KeyError:
        raise ValueError(f"unknown geometry {name!r} (expected one of {sorted(GEOMETRIES)})") \
            from None


def geometry_for_shape(shape: tuple[int, ...]) -> Geometry | None:
    for g in GEOMETRIES.values():
        if g.shape == tuple(shape):
            return g
    return None
