"""`project` stage: elevation max-projection + R^4 compensation into Zarr, per sequence."""
from __future__ import annotations

from typing import Literal

from .base import Outputs, Procs, Section


class ProjectConfig(Section):
    channels: Literal[5, 66] = 5    # 66 = 64 Doppler bins + range + azimuth (full geometry)
    scheduler: str = "threads"  # threads | processes | tcp://host:port (dask.distributed)
    workers: Procs = 2
    inflater: Literal["libdeflate", "isal"] = "libdeflate"
    on_bad_frame: Literal["fail", "nan"] = "fail"  # nan: write NaNs, list it in bad_frames


class ProjectOutputs(Outputs):
    channels: list[str]
    shape: list[int]                # (channel, range, azimuth) of one frame
    geometry: str
    n_frames: int
    bad_frames: list[dict]          # {"frame_id", "file", "reason"} (on_bad_frame: nan)
