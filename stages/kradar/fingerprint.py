"""Identities of K-RADAR source files that do not depend on where the root lives.

Partition fingerprints (project, teacher) are built from these, so the same data under another
root — a re-simulated tree in a new artifact, a colleague's copy — gives the same fingerprint,
and a changed file changes only its own sequence's.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

_TAIL_BYTES = 4096  # a zlib stream ends with the Adler-32 of all its data: the tail is a checksum


def root_relative(path: str | Path) -> str:
    """`<root>/<seq>/<folder>/<file>` -> `<seq>/<folder>/<file>` (the layout is fixed)."""
    return "/".join(Path(path).parts[-3:])


def tail_identity(path: str | Path) -> str:
    """Size and a digest of the last 4 KB: cheap for 275 MB tesseracts, whose compressed
    stream ends with a checksum of the whole array."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            f.seek(max(0, size - _TAIL_BYTES))
            tail = f.read()
    except OSError as e:
        return f"unreadable:{e.errno}"
    return f"{size}:{hashlib.blake2b(tail, digest_size=16).hexdigest()}"


def content_identity(path: str | Path) -> str:
    """Size and a digest of the whole file (camera PNGs: a few MB, and a PNG's tail is a
    constant IEND chunk, so its tail identifies nothing)."""
    h = hashlib.blake2b(digest_size=16)
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError as e:
        return f"unreadable:{e.errno}"
    return f"{size}:{h.hexdigest()}"
