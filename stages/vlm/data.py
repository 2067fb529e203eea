"""Reading the captions artifact for Stage 2 (clear errors that name the file and line)."""
from __future__ import annotations

from pathlib import Path

FORMATS = ("prose", "json")


def read_captions(path: Path, fmt: str) -> list[dict]:
    """All records of `captions.jsonl`, each checked to carry frame_id, split and `fmt` text."""
    from stages.common.jsonl import InputError, read_jsonl

    if fmt not in FORMATS:
        raise ValueError(f"{path}: caption format {fmt!r} is not one of {FORMATS}")
    records = []
    for n, rec in read_jsonl(path):
        for key in ("frame_id", "split", fmt):
            if not isinstance(rec.get(key), str):
                raise InputError(f"{path}:{n}: key {key!r} missing or not a string")
        records.append(rec)
    return records


def caption_format(captions_art) -> str:
    fmt = captions_art.outputs.get("format")
    if fmt not in FORMATS:
        raise ValueError(f"captions artifact {captions_art.key[:12]}: outputs.format={fmt!r}, "
                         f"expected one of {FORMATS}")
    return fmt


def split(records: list[dict], name: str) -> list[dict]:
    return [r for r in records if r["split"] == name]
