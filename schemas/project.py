"""`project` stage: elevation max-projection + R^4 compensation into Zarr, per sequence."""
from __future__ import annotations

from typing import Literal

from .base import Outputs, Section


class ProjectConfig(Section):
    channels: Literal[5, 66] = 5
    scheduler: str = "threads"  # threads | processes | tcp://host:port (dask.distributed)
    workers: int = 2


class ProjectOutputs(Outputs):
    channels: list[str]
