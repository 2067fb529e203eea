"""A frame's range–azimuth power map from the `project` stage's per-sequence Zarr group."""
from __future__ import annotations

import numpy as np

from artifacts.view import Artifact

_COORD_CHANNELS = ("range", "azimuth")


def _matches(stored, frame_id: str) -> bool:
    """Zarr frame ids may be the full "<seq>/<idx>" or just the radar index."""
    s = stored.decode() if isinstance(stored, bytes) else str(stored)
    idx = frame_id.rsplit("/", 1)[-1]
    return s == frame_id or s == idx or (s.isdigit() and idx.isdigit() and int(s) == int(idx))


def power_channels(names: list[str]) -> list[int]:
    """Channels holding radar power: channel 0 in 5ch (compensated total power); in 66ch the
    Doppler bins, i.e. every channel that is not a range/azimuth coordinate channel (the
    heatmap is their max, as the projection took the max over elevation)."""
    if len(names) <= 5:
        return [0]
    power = [i for i, n in enumerate(names) if not any(c in n.lower() for c in _COORD_CHANNELS)]
    # Unnamed channels: design.md §5 puts range and azimuth last.
    return power if len(power) < len(names) else list(range(len(names) - 2))


def load_heatmap(project: Artifact, seq, frame_id: str):
    """(map (range, azimuth), range_m, azimuth_deg) for one frame, or None if it is not stored."""
    from stages.kradar.zarr_io import open_group

    try:
        path = project.part(str(seq)) / "radar.zarr"
    except KeyError:
        return None
    if not path.exists():
        return None
    group = open_group(path)
    ids = group["frame_id"][:]
    hits = [i for i, s in enumerate(ids.tolist()) if _matches(s, frame_id)]
    if not hits:
        return None
    names = [str(c) for c in group["channel"][:].tolist()] if "channel" in group \
        else [str(i) for i in range(group["radar"].shape[1])]
    chans = power_channels(names)
    cube = np.asarray(group["radar"][hits[0]], dtype=np.float32)   # (channel, range, azimuth)
    image = cube[chans].max(axis=0)
    return image, np.asarray(group["range_m"][:], float), np.asarray(group["azimuth_deg"][:],
                                                                       float)
