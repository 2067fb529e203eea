"""Zarr v3 layout of projected frames (docs/architecture.md, `project`).

`parts/<seq>/radar.zarr` is a group with
* `radar`: float32 (frame, channel, range, azimuth), one chunk per frame (each frame is written
  by exactly one task, so no two writers ever share a chunk);
* coordinates `frame_id` (frame), `channel` (channel), `range_m` (range), `azimuth_deg`
  (azimuth), listed in `radar`'s `coordinates` attribute so `xarray.open_zarr` attaches them.
Codec: single-threaded Zstd at a fixed level, so the same data always gives the same bytes
(multi-threaded Blosc does not; peers.md) and chunk digests can prove a pulled copy equal.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

STORE_NAME = "radar.zarr"
DIMS = ("frame", "channel", "range", "azimuth")
ZSTD_LEVEL = 3


def create_radar(part_dir: Path, frame_ids: list[str], channels: list[str], range_m: np.ndarray,
                 azimuth_deg: np.ndarray):
    """Create `part_dir/radar.zarr` with coordinates and an empty `radar` array; returns it."""
    import zarr
    from zarr.codecs import ZstdCodec

    group = zarr.open_group(part_dir / STORE_NAME, mode="w", zarr_format=3)
    shape = (len(frame_ids), len(channels), len(range_m), len(azimuth_deg))
    radar = group.create_array("radar", shape=shape, chunks=(1, *shape[1:]), dtype="float32",
                               dimension_names=DIMS, compressors=ZstdCodec(level=ZSTD_LEVEL),
                               fill_value=np.nan)
    radar.attrs["coordinates"] = "frame_id range_m azimuth_deg"
    for name, values, dim in (("frame_id", np.array(frame_ids, dtype=str), "frame"),
                              ("channel", np.array(channels, dtype=str), "channel"),
                              ("range_m", np.asarray(range_m, np.float64), "range"),
                              ("azimuth_deg", np.asarray(azimuth_deg, np.float64), "azimuth")):
        dtype = values.dtype if values.dtype.kind == "f" else str  # str: variable-length UTF-8
        coord = group.create_array(name, shape=values.shape, dtype=dtype, dimension_names=(dim,),
                                   compressors=ZstdCodec(level=ZSTD_LEVEL))
        coord[:] = values
    return radar


def open_radar(part_dir: Path):
    """The lazy `radar` array of one partition and its frame ids, in frame order."""
    import zarr

    group = zarr.open_group(Path(part_dir) / STORE_NAME, mode="r", zarr_format=3)
    return group["radar"], [str(f) for f in group["frame_id"][:]]


def load_stats(project_artifact_dir: Path) -> dict:
    """{"channel": [...], "mean": [...], "std": [...]} over the train split."""
    path = Path(project_artifact_dir) / "stats.json"
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)
