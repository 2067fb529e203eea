"""Canonical encodings and digests: recipe keys (sha256) and file content digests (blake2b)."""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

DIGEST_ALGO = "blake2b"
_BLOCK = 1 << 20


def canonical_json(obj: Any) -> str:
    """An injective text encoding: sorted keys, no whitespace, no NaN.

    JSON quoting delimits every component, so two different recipes can never encode to the
    same string (unlike concatenating fields without a delimiter).
    """
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False)


def recipe_key(recipe: dict[str, Any]) -> str:
    """The 64-hex recipe key of a stage run or a partition."""
    return hashlib.sha256(canonical_json(recipe).encode()).hexdigest()


def bytes_digest(data: bytes) -> str:
    return f"{DIGEST_ALGO}:{hashlib.blake2b(data, digest_size=32).hexdigest()}"


def file_digest(path: str | os.PathLike[str]) -> str:
    """Digest of a file's bytes, e.g. 'blake2b:3f...'."""
    h = hashlib.blake2b(digest_size=32)
    with open(path, "rb") as f:
        while block := f.read(_BLOCK):
            h.update(block)
    return f"{DIGEST_ALGO}:{h.hexdigest()}"


def tree_files(root: Path, skip_top: frozenset[str] = frozenset()) -> list[str]:
    """Relative POSIX paths of the regular files under `root`, sorted.

    Symlinks and special files are refused: an artifact holds only plain files, so nothing in
    it can point outside the store. Top-level directories in `skip_top` are not walked.
    """
    out: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root):
        if Path(dirpath) == root:
            dirnames[:] = [d for d in dirnames if d not in skip_top]
        for name in dirnames + filenames:
            p = Path(dirpath, name)
            if p.is_symlink():
                raise ValueError(f"{p}: symlinks are not allowed in an artifact")
        for name in filenames:
            p = Path(dirpath, name)
            if not p.is_file():
                raise ValueError(f"{p}: only regular files are allowed in an artifact")
            out.append(p.relative_to(root).as_posix())
        dirnames.sort()
    return sorted(out)


def digest_tree(root: Path, skip_top: frozenset[str] = frozenset()) -> dict[str, dict[str, Any]]:
    """{relpath: {"digest", "size"}} for every file under `root` (except `skip_top` dirs)."""
    return {rel: {"digest": file_digest(root / rel), "size": (root / rel).stat().st_size}
            for rel in tree_files(root, skip_top)}
