"""Content identity of K-RADAR source data, cheap enough for `pipeline status` on 13 TB.

Each file of a sequence that `ingest` reads is identified by its content: labels, calibration
and description by a digest of their bytes, camera PNGs likewise, tesseracts by their size and
last 4 KB (a zlib stream ends with the Adler-32 of all its data; stages/kradar/fingerprint.py).
An identity is computed once and cached by (path, size, mtime_ns, inode), as DVC's state does,
so a no-op stats each file and reads none. Paths in the result are relative to the root, so
the same data under two mount points has the same identity (docs/store.md §1.3).

Imports nothing heavy: the registry calls it while computing keys.
"""
from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from pathlib import Path

# Folders of a sequence whose files ingest reads, and how each is identified.
FOLDERS = {"info_label": "full", "info_calib": "full", "radar_tesseract": "tail",
           "cam-front": "full"}
TOP_FILES = ("description.txt",)
_TAIL = 4096


def _digest(path: str, how: str, size: int) -> str:
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        if how == "tail":
            f.seek(max(0, size - _TAIL))
            h.update(f.read())
        else:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return f"{how}:{size}:{h.hexdigest()}"


class IdentityCache:
    """path -> [size, mtime_ns, inode, identity], persisted as JSON (disposable)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.entries: dict[str, list] = {}
        self.dirty = False
        if path is not None:
            try:
                self.entries = json.loads(Path(path).read_text())
            except (OSError, ValueError):
                self.entries = {}

    def identity(self, path: str, st: os.stat_result, how: str) -> str:
        hit = self.entries.get(path)
        if hit is not None and hit[:3] == [st.st_size, st.st_mtime_ns, st.st_ino]:
            return hit[3]
        ident = _digest(path, how, st.st_size)
        self.entries[path] = [st.st_size, st.st_mtime_ns, st.st_ino, ident]
        self.dirty = True
        return ident

    def save(self) -> None:
        if not (self.dirty and self.path is not None):
            return
        tmp = Path(f"{self.path}.{os.getpid()}.tmp")
        try:
            tmp.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(self.entries, separators=(",", ":")))
            os.replace(tmp, self.path)
        except OSError:  # a read-only store: identities are recomputed next time
            tmp.unlink(missing_ok=True)


def sequence_identity(seq_dir: Path, cache: IdentityCache) -> dict[str, str]:
    """Sequence-relative file -> identity, over the files ingest reads."""
    out: dict[str, str] = {}
    for name in TOP_FILES:
        p = os.path.join(seq_dir, name)
        try:
            out[name] = cache.identity(p, os.stat(p), "full")
        except OSError:
            pass
    for folder, how in FOLDERS.items():
        try:
            entries = sorted(os.scandir(os.path.join(seq_dir, folder)), key=lambda e: e.name)
        except OSError:
            continue
        for e in entries:
            try:
                st = e.stat()
                if not e.is_file():
                    continue
                out[f"{folder}/{e.name}"] = cache.identity(e.path, st, how)
            except OSError as err:
                out[f"{folder}/{e.name}"] = f"unreadable:{err.errno}"
    return out


def sequences_identity(roots: Iterable[str], wanted: Iterable[int],
                       cache_file: Path | None = None) -> dict[int, dict[str, str] | None]:
    """Sequence -> {sequence-relative file: identity} for the wanted sequences under the roots
    (None: in no root). The first root holding a sequence wins (ingest reports duplicates)."""
    cache = IdentityCache(cache_file)
    out: dict[int, dict[str, str] | None] = {}
    roots = [str(r) for r in roots]
    for seq in sorted(set(wanted)):
        out[seq] = None
        for root in roots:
            d = os.path.join(root, str(seq))
            if os.path.isdir(d):
                out[seq] = sequence_identity(Path(d), cache)
                break
    cache.save()
    return out
