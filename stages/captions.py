"""`captions` stage: prose and JSON ground-truth captions for every ingested frame."""
from __future__ import annotations

from pathlib import Path

from artifacts.view import Artifact
from schemas.captions import CaptionsConfig
from stages.captioning import render
from stages.common.frames import iter_frames
from stages.common.jsonl import InputError, write_jsonl
from stages.captioning.vocab import CLASS_WORDS
from stages.common.progress import track
from typing import Annotated, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `captions` reads (stages/common/inputs.py)."""
    ingest: Annotated[Artifact, Reads("train", "val", "test")]

_FRAME_KEYS = ("frame_id", "seq", "split", "weather", "objects")
_OBJECT_KEYS = ("class", "range_m", "azimuth_deg")


def caption_frame(frame: dict, cfg: CaptionsConfig) -> dict:
    """One captions.jsonl row from one frames.jsonl row."""
    count, objs, prose, json = render.captions(frame["objects"], cfg)
    return {"frame_id": frame["frame_id"], "seq": frame["seq"], "split": frame["split"],
            "weather": frame["weather"], "prose": prose, "json": json,
            "n_objects": count,
            "objects": [o.as_json() for o in objs]}


def run(cfg: CaptionsConfig, inputs: Inputs, out: Path, scratch: Path) -> dict:
    frames = list(iter_frames(inputs["ingest"], _FRAME_KEYS))
    rows, n_fov = [], 0
    for path, lineno, frame in track(frames, "captions"):
        for j, o in enumerate(frame["objects"]):
            missing = [k for k in _OBJECT_KEYS if k not in o]
            if missing:
                raise InputError(f"{path}:{lineno}: objects[{j}] lacks {', '.join(missing)}")
        try:
            row = caption_frame(frame, cfg)
        except ValueError as exc:  # an unknown class
            raise InputError(f"{path}:{lineno}: {exc}") from None
        n_fov += row["n_objects"]
        rows.append(row)
    write_jsonl(out / "captions.jsonl", rows)
    return {"format": cfg.format, "n_frames": len(rows), "top_k": cfg.top_k,
            "class_words": dict(CLASS_WORDS), "n_objects_fov": n_fov,
            "n_objects_described": sum(len(r["objects"]) for r in rows),
            "json_count": cfg.json_count, "max_range_m": cfg.max_range_m,
            "max_abs_azimuth_deg": cfg.max_abs_azimuth_deg}
