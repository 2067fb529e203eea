"""JSON Lines and JSON files: read with errors that name file and line, write atomically."""
from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path


class InputError(ValueError):
    """Bad input data; the message names the file, line and key."""


def read_jsonl(path: Path, required: tuple[str, ...] = ()) -> Iterator[tuple[int, dict]]:
    """(line number, object) per non-blank line; InputError names file:line on bad input."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    with path.open(encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except ValueError as exc:
                raise InputError(f"{path}:{lineno}: not valid JSON ({exc})") from None
            if not isinstance(obj, dict):
                raise InputError(f"{path}:{lineno}: expected a JSON object, got "
                                 f"{type(obj).__name__}")
            missing = [k for k in required if k not in obj]
            if missing:
                raise InputError(f"{path}:{lineno}: missing key(s) {', '.join(missing)}")
            yield lineno, obj


def _atomic_write(path: Path, write) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_jsonl(path: Path, rows: Iterable[dict]) -> None:
    _atomic_write(path, lambda fh: fh.writelines(
        json.dumps(r, ensure_ascii=False) + "\n" for r in rows))


def write_json(path: Path, obj) -> None:
    _atomic_write(path, lambda fh: json.dump(obj, fh, indent=2, allow_nan=False))


def write_text(path: Path, text: str) -> None:
    _atomic_write(path, lambda fh: fh.write(text))
