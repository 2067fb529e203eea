"""Reading `ingest`'s frame index and the per-frame labels the probes use (no heavy imports)."""
from __future__ import annotations

import json
from pathlib import Path

BUS_OR_TRUCK = "Bus or Truck"  # the K-RADAR class name (kradar-format.md §4)


def read_frames(path: Path) -> list[dict]:
    """`frames.jsonl` records; a malformed line is an error naming file and line."""
    frames = []
    with open(path) as f:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                if not isinstance(rec["frame_id"], str) or not isinstance(rec["split"], str):
                    raise TypeError("frame_id and split must be strings")
                rec["files"]["camera"]  # noqa: B018 (required key)
            except (ValueError, KeyError, TypeError) as e:
                raise ValueError(f"{path}:{lineno}: not a frame record ({e!r})") from e
            frames.append(rec)
    return frames


def fov_objects(rec: dict, max_range_m: float, max_abs_azimuth_deg: float) -> list[dict]:
    """Objects of a frame inside the captions' field of view (design.md §5)."""
    return [o for o in rec.get("objects", [])
            if o["range_m"] <= max_range_m and abs(o["azimuth_deg"]) <= max_abs_azimuth_deg]
