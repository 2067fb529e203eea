"""Content identity of K-RADAR source data, cheap enough for `pipeline status` on 13 TB.

Each file of a sequence that `ingest` reads is identified by its content: labels, calibration
and description by a digest of their bytes, camera PNGs likewise, tesseracts by their size and
last 4 KB (a zlib stream ends with the Adler-32 of all its data; stages/kradar/fingerprint.py).
An identity is computed once and cached by (path, size, mtime_ns, inode), as DVC's state does,
so a no-op stats each file and reads none. A key holds only a digest of a sequence's
{file: identity} map (`sequences_digest`), itself cached by the sequence's stat signature, so
a no-op builds no 1,800-entry map per sequence either; the map is kept in the sequence's
`ingest` partition manifest, where `status --explain` finds the file that changed. Paths in the result are relative to the root, so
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


def _scan(seq_dir: Path) -> list[tuple[str, str, str, os.stat_result | None, str | None]]:
    """(sequence-relative name, how, path, stat, error) of the files ingest reads, by folder
    then name. Stats only: no file is opened."""
    out = []
    for name in TOP_FILES:
        p = os.path.join(seq_dir, name)
        try:
            out.append((name, "full", p, os.stat(p), None))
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
                if e.is_file():
                    out.append((f"{folder}/{e.name}", how, e.path, st, None))
            except OSError as err:
                out.append((f"{folder}/{e.name}", how, e.path, None, f"unreadable:{err.errno}"))
    return out


def _signature(scan) -> str:
    """What the per-file cache keys on, for a whole sequence: names, sizes, mtimes, inodes (and
    how files are identified)."""
    lines = [repr((FOLDERS, TOP_FILES, _TAIL))]
    lines += [f"{rel}\0{err}" if st is None else
              f"{rel}\0{st.st_size}\0{st.st_mtime_ns}\0{st.st_ino}" for rel, _, _, st, err in scan]
    return hashlib.blake2b("\n".join(lines).encode(), digest_size=16).hexdigest()


def _identities(scan, cache: IdentityCache) -> dict[str, str]:
    return {rel: err if st is None else cache.identity(path, st, how)
            for rel, how, path, st, err in scan}


def map_digest(files: dict[str, str]) -> str:
    """The digest of a sequence's {file: identity} map, as its key holds it."""
    body = json.dumps(files, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return "blake2b:" + hashlib.blake2b(body.encode(), digest_size=32).hexdigest()


def sequence_identity(seq_dir: Path, cache: IdentityCache) -> dict[str, str]:
    """Sequence-relative file -> identity, over the files ingest reads."""
    return _identities(_scan(seq_dir), cache)


def _find(roots: list[str], seq: int) -> str | None:
    for root in roots:
        d = os.path.join(root, str(seq))
        if os.path.isdir(d):
            return d
    return None


def sequences_identity(roots: Iterable[str], wanted: Iterable[int],
                       cache_file: Path | None = None) -> dict[int, dict[str, str] | None]:
    """Sequence -> {sequence-relative file: identity} for the wanted sequences under the roots
    (None: in no root). The first root holding a sequence wins (ingest reports duplicates)."""
    cache = IdentityCache(cache_file)
    roots = [str(r) for r in roots]
    out: dict[int, dict[str, str] | None] = {}
    for seq in sorted(set(wanted)):
        d = _find(roots, seq)
        out[seq] = None if d is None else sequence_identity(Path(d), cache)
    cache.save()
    return out


def sequences_digest(roots: Iterable[str], wanted: Iterable[int],
                     cache_file: Path | None = None) -> dict[int, str | None]:
    """Sequence -> `map_digest` of its identity map (None: in no root), what the key holds.

    A no-op stats every file but builds no map: a sequence whose files' (name, size, mtime_ns,
    inode) signature is the one cached beside `cache_file` (`<name>_sequences.json`) gets its
    cached digest, and the per-file cache (15 MB for K-RADAR's 105k files) is not even read.
    Any other sequence gets its map from the per-file cache, as `sequences_identity`."""
    seq_file = None if cache_file is None else \
        Path(cache_file).with_name(f"{Path(cache_file).stem}_sequences.json")
    known = IdentityCache(seq_file)        # seq dir -> [signature, digest]
    files: IdentityCache | None = None
    roots = [str(r) for r in roots]
    out: dict[int, str | None] = {}
    for seq in sorted(set(wanted)):
        d = _find(roots, seq)
        if d is None:
            out[seq] = None
            continue
        scan = _scan(Path(d))
        sig = _signature(scan)
        hit = known.entries.get(d)
        if isinstance(hit, list) and len(hit) == 2 and hit[0] == sig:
            out[seq] = hit[1]
            continue
        files = files or IdentityCache(cache_file)
        out[seq] = map_digest(_identities(scan, files))
        known.entries[d] = [sig, out[seq]]
        known.dirty = True
    if files is not None:
        files.save()
    known.save()
    return out
