"""`project` stage: elevation max-projection + R^4 compensation into Zarr, per sequence."""
from __future__ import annotations

from typing import Literal

from pydantic import model_validator

from .base import Outputs, Procs, Section


class ProjectConfig(Section):
    channels: Literal[5, 66] = 5    # 66 = 64 Doppler bins + range + azimuth (full geometry)
    scheduler: str = "threads"  # threads | processes | tcp://host:port (dask.distributed)
    workers: Procs = 2
    inflater: Literal["libdeflate", "isal"] = "libdeflate"
    on_bad_frame: Literal["fail", "nan"] = "fail"  # nan: write NaNs, list it in bad_frames
    # also write how far up each bin's return reaches (stages/kradar/elevation.py), which the
    # elevation maximum drops; the truck classifier reads it (decision 0253); libdeflate only
    elevation_maps: bool = True

    @model_validator(mode="after")
    def _elevation_needs_the_whole_tesseract(self):
        if self.elevation_maps and self.inflater != "libdeflate":
            raise ValueError("project.elevation_maps needs project.inflater: libdeflate (the "
                             "streaming isal reader keeps only the elevation maximum); set "
                             "project.elevation_maps: false to read with isal")
        return self


class ProjectOutputs(Outputs):
    channels: list[str]
    shape: list[int]                # (channel, range, azimuth) of one frame
    geometry: str
    n_frames: int
    bad_frames: list[dict]          # {"frame_id", "file", "reason"} (on_bad_frame: nan)
    elevation_maps: list[str] = []  # the maps in each partition's `elevation` array, if any
