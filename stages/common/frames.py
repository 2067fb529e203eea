"""`frames.jsonl`, the ingest artifact's frame index: its reader and the per-frame labels that
several stages derive from it. Kept apart from `stages.ingest` so that stages reading the
index do not import (and so hash, design.md §4) the K-RADAR reader."""
from __future__ import annotations

from pathlib import Path

FRAMES_FILE = "frames.jsonl"
BUS_OR_TRUCK = "Bus or Truck"  # the K-RADAR class name (kradar-format.md §4)


def fov_objects(rec: dict, max_range_m: float, max_abs_azimuth_deg: float) -> list[dict]:
    """Objects of a frame inside the captions' field of view (design.md §5)."""
    return [o for o in rec.get("objects", [])
            if o["range_m"] <= max_range_m and abs(o["azimuth_deg"]) <= max_abs_azimuth_deg]


def read_frames(ingest_dir: Path) -> list[dict]:
    """The frame index of an ingest artifact, in file order; a malformed line is an error
    naming the file and line (artifacts can come from a shared remote)."""
    from stages.common.jsonl import InputError, read_jsonl

    path = Path(ingest_dir) / FRAMES_FILE
    frames = []
    for lineno, rec in read_jsonl(path, ("frame_id", "split", "files")):
        if not isinstance(rec["frame_id"], str) or not isinstance(rec["split"], str):
            raise InputError(f"{path}:{lineno}: frame_id and split must be strings")
        if not isinstance(rec["files"], dict) or "camera" not in rec["files"]:
            raise InputError(f"{path}:{lineno}: files.camera missing")
        frames.append(rec)
    return frames
