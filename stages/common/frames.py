"""`frames.jsonl`, the ingest artifact's frame index: its reader and the per-frame labels that
several stages derive from it. Kept apart from `stages.ingest` so that stages reading the
index do not import (and so hash, design.md §4) the K-RADAR reader."""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

FRAMES_FILE = "frames.jsonl"
BUS_OR_TRUCK = "Bus or Truck"  # the K-RADAR class name (kradar-format.md §4)


def fov_objects(rec: dict, max_range_m: float, max_abs_azimuth_deg: float) -> list[dict]:
    """Objects of a frame inside the captions' field of view (design.md §5)."""
    return [o for o in rec.get("objects", [])
            if o["range_m"] <= max_range_m and abs(o["azimuth_deg"]) <= max_abs_azimuth_deg]


def sensor_fault(rec: dict, sensor: str) -> str | None:
    """Why ingest found the frame's `sensor` file ("tesseract" | "camera") unusable, or None."""
    return rec.get("faults", {}).get(sensor)


def frame_sources(ingest: Any, parts: Any = None) -> list[Path]:
    """The frames.jsonl files of an ingest artifact: one per sequence partition (in sequence
    order; only the sequences this stage reads, docs/store.md §1.3), or a single artifact-level
    file (a hand-made index, or a directory given as a path)."""
    if isinstance(ingest, (str, Path)):
        return [Path(ingest) / FRAMES_FILE]
    names = ingest.parts if parts is None else [n for n in ingest.parts if n in set(parts)]
    if not ingest.parts:
        return [ingest.path / FRAMES_FILE]
    return [ingest.part(n) / FRAMES_FILE
            for n in sorted(names, key=lambda n: (not n.isdigit(), int(n) if n.isdigit() else 0, n))]


def iter_frames(ingest: Any, keys: tuple[str, ...] = ("frame_id", "split", "files"),
                parts: Any = None) -> Iterator[tuple[Path, int, dict]]:
    """(file, line, record) over the frame index; a malformed line is an error naming the file
    and line (artifacts can come from a shared remote). Root-relative source paths are resolved
    against the artifact's roots (the consumer's own ingest.roots or simulate artifact)."""
    from stages.common.jsonl import InputError, read_jsonl

    roots = tuple(getattr(ingest, "roots", ()) or ())
    for path in frame_sources(ingest, parts):
        root_of: dict[Any, Path | None] = {}
        for lineno, rec in read_jsonl(path, keys):
            if not isinstance(rec["frame_id"], str) or not isinstance(rec["split"], str):
                raise InputError(f"{path}:{lineno}: frame_id and split must be strings")
            if "files" in keys and (not isinstance(rec["files"], dict)
                                    or "camera" not in rec["files"]):
                raise InputError(f"{path}:{lineno}: files.camera missing")
            if roots and isinstance(rec.get("files"), dict):
                seq = rec.get("seq")
                if seq not in root_of:
                    root_of[seq] = next((r for r in roots if (r / str(seq)).is_dir()), None)
                root = root_of[seq]
                if root is None:
                    raise InputError(f"{path}:{lineno}: sequence {seq} is in none of the roots "
                                     f"{', '.join(map(str, roots))} (ingest.roots, or the "
                                     f"simulate artifact in this store)")
                rec["files"] = {k: v if v is None or Path(v).is_absolute() else str(root / v)
                                for k, v in rec["files"].items()}
            yield path, lineno, rec


def read_frames(ingest: Any, parts: Any = None) -> list[dict]:
    """The frame index of an ingest artifact (an Artifact, or a directory holding
    frames.jsonl), in sequence then file order, source paths resolved (`iter_frames`);
    `parts`: only these sequence partitions."""
    return [rec for _, _, rec in iter_frames(ingest, parts=parts)]
