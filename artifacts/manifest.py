"""Manifest checks. Every manifest read from a remote is untrusted: it may only name plain
relative paths inside its own artifact, and must describe the artifact it was fetched as."""
from __future__ import annotations

import re
from pathlib import PurePosixPath
from typing import Any

KEY_RE = re.compile(r"[0-9a-f]{64}")
NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,127}")
DIGEST_RE = re.compile(r"blake2b:[0-9a-f]{64}")
MANIFEST = "manifest.json"


class StoreError(Exception):
    """Any store failure; the message names the artifact and the file concerned."""


class DamagedArtifactError(StoreError):
    """A committed artifact's files differ from its manifest (missing, or of another size)."""


class UnsafeManifestError(StoreError):
    """A manifest names something outside its artifact, or is malformed."""


def check_name(name: Any, what: str, where: str) -> str:
    if not isinstance(name, str) or not NAME_RE.fullmatch(name) or name in (".", ".."):
        raise UnsafeManifestError(f"{where}: invalid {what} {name!r}")
    return name


def check_relpath(rel: Any, where: str) -> str:
    """A stored file's path: relative, POSIX, no '..' or '.' parts, no backslashes."""
    if not isinstance(rel, str) or not rel:
        raise UnsafeManifestError(f"{where}: file path must be a non-empty string, got {rel!r}")
    p = PurePosixPath(rel)
    if p.is_absolute() or rel.startswith("/") or "\\" in rel or "\x00" in rel:
        raise UnsafeManifestError(f"{where}: absolute or non-POSIX path {rel!r} rejected")
    if any(part in ("..", ".", "") for part in rel.split("/")):
        raise UnsafeManifestError(f"{where}: path {rel!r} escapes its artifact ('..' or '.')")
    return rel


def check_files(files: Any, where: str) -> dict[str, dict[str, Any]]:
    if not isinstance(files, dict):
        raise UnsafeManifestError(f"{where}: 'files' must be an object")
    for rel, entry in files.items():
        check_relpath(rel, where)
        if (not isinstance(entry, dict) or not isinstance(entry.get("digest"), str)
                or not DIGEST_RE.fullmatch(entry["digest"])
                or not isinstance(entry.get("size"), int) or entry["size"] < 0):
            raise UnsafeManifestError(f"{where}: bad entry for file {rel!r}")
    return files


def check_artifact_manifest(m: Any, stage: str, key: str, where: str) -> dict[str, Any]:
    """Validate an artifact manifest's structure and every path it names."""
    if not isinstance(m, dict):
        raise UnsafeManifestError(f"{where}: manifest is not a JSON object")
    if m.get("stage") != stage or m.get("key") != key:
        raise UnsafeManifestError(
            f"{where}: manifest describes {m.get('stage')!r}/{m.get('key')!r}, "
            f"expected {stage!r}/{key[:12]}")
    if not isinstance(m.get("schema_version"), int):
        raise UnsafeManifestError(f"{where}: manifest has no integer 'schema_version'")
    files = check_files(m.get("files", {}), where)
    for rel in files:
        if rel == MANIFEST or rel.split("/")[0] == "parts":
            raise UnsafeManifestError(f"{where}: reserved path {rel!r} in 'files'")
    parts = m.get("partitions", {})
    if not isinstance(parts, dict):
        raise UnsafeManifestError(f"{where}: 'partitions' must be an object")
    for name, entry in parts.items():
        check_name(name, "partition name", where)
        if not isinstance(entry, dict) or not KEY_RE.fullmatch(str(entry.get("key", ""))):
            raise UnsafeManifestError(f"{where}: partition {name!r} has no valid key")
        check_files(entry.get("files", {}), f"{where} partition {name!r}")
    return m


def check_partition_manifest(m: Any, stage: str, pkey: str, where: str) -> dict[str, Any]:
    if not isinstance(m, dict) or m.get("stage") != stage or m.get("key") != pkey:
        raise UnsafeManifestError(f"{where}: partition manifest does not describe "
                                  f"{stage!r}/{pkey[:12]}")
    check_name(m.get("partition"), "partition name", where)
    files = check_files(m.get("files", {}), where)
    if MANIFEST in files:
        raise UnsafeManifestError(f"{where}: reserved path {MANIFEST!r} in 'files'")
    return m
