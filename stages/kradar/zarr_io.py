"""Zarr v3 layout of projected frames (docs/architecture.md, `project`).

`parts/<seq>/radar.zarr` is a group with
* `radar`: float32 (frame, channel, range, azimuth), one chunk per frame (each frame is written
  by exactly one task, so no two writers ever share a chunk);
* coordinates `frame_id` (frame), `channel` (channel), `range_m` (range), `azimuth_deg`
  (azimuth), listed in `radar`'s `coordinates` attribute so `xarray.open_zarr` attaches them.
Codec: single-threaded Zstd at a fixed level, so the same data always gives the same bytes
(multi-threaded Blosc does not; peers.md) and chunk digests can prove a pulled copy equal.

No silent fill (decision 0150): every chunk is written (`write_empty_chunks`, so a NaN frame of
`on_bad_frame: nan` is a stored chunk too), and `open_group` reads through a store on which a
missing chunk raises `MissingChunkError` naming the file, where Zarr would return the fill
value (a deleted chunk of `radar` read as NaN frames).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

STORE_NAME = "radar.zarr"
DIMS = ("frame", "channel", "range", "azimuth")
ZSTD_LEVEL = 3


class MissingChunkError(FileNotFoundError):
    """A chunk of a Zarr array is absent: the array is damaged (never filled in silently)."""


def _is_chunk_key(key: str) -> bool:
    # Zarr v3 default chunk key encoding: "<array path>/c/<i>/<j>/..." (metadata: zarr.json).
    parts = key.split("/")
    return "c" in parts[:-1] and parts[-1] != "zarr.json"


def _strict_store(path: Path):
    from zarr.storage import LocalStore

    class StrictLocalStore(LocalStore):
        async def get(self, key, prototype=None, byte_range=None):  # noqa: ANN001, ANN202
            value = await super().get(key, prototype, byte_range)
            if value is None and _is_chunk_key(key):
                raise MissingChunkError(f"{self.root / key}: Zarr chunk is missing (the array is "
                                        f"damaged; recompute it with `pipeline run --force`)")
            return value

        async def get_partial_values(self, prototype, key_ranges):  # noqa: ANN001, ANN202
            key_ranges = list(key_ranges)
            values = await super().get_partial_values(prototype, key_ranges)
            for (key, _), value in zip(key_ranges, values):
                if value is None and _is_chunk_key(key):
                    raise MissingChunkError(f"{self.root / key}: Zarr chunk is missing")
            return values

    return StrictLocalStore(Path(path), read_only=True)


def open_group(path: Path | str):
    """Open a Zarr group read-only; reading a chunk that is not on disk raises
    MissingChunkError instead of returning the array's fill value."""
    import zarr

    if not Path(path).is_dir():
        raise FileNotFoundError(f"missing Zarr group {path}")
    return zarr.open_group(_strict_store(Path(path)), mode="r")


def create_radar(part_dir: Path, frame_ids: list[str], channels: list[str], range_m: np.ndarray,
                 azimuth_deg: np.ndarray):
    """Create `part_dir/radar.zarr` with coordinates and an empty `radar` array; returns it."""
    import zarr
    from zarr.codecs import ZstdCodec

    group = zarr.open_group(part_dir / STORE_NAME, mode="w", zarr_format=3)
    shape = (len(frame_ids), len(channels), len(range_m), len(azimuth_deg))
    radar = group.create_array("radar", shape=shape, chunks=(1, *shape[1:]), dtype="float32",
                               dimension_names=DIMS, compressors=ZstdCodec(level=ZSTD_LEVEL),
                               fill_value=np.nan, config={"write_empty_chunks": True})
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


def create_elevation(radar, names: list[str]):
    """Add an empty `elevation` array beside `radar` (the array `create_radar` returned): one
    (len(names), R, A) map stack per frame (`stages.kradar.elevation`); returns it."""
    import zarr
    from zarr.codecs import ZstdCodec

    group = zarr.open_group(radar.store, mode="a")
    n, _, h, w = radar.shape
    shape = (n, len(names), h, w)
    elevation = group.create_array("elevation", shape=shape, chunks=(1, *shape[1:]),
                                   dtype="float32", dimension_names=("frame", "map", "range",
                                                                     "azimuth"),
                                   compressors=ZstdCodec(level=ZSTD_LEVEL), fill_value=np.nan,
                                   config={"write_empty_chunks": True})
    elevation.attrs["maps"] = list(names)
    return elevation


def open_radar(part_dir: Path):
    """The lazy `radar` array of one partition and its frame ids, in frame order."""
    group = open_group(Path(part_dir) / STORE_NAME)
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
