"""Remotes on any fsspec URL (a plain directory, file://, s3://...): digest-verified push and
pull of whole artifacts and of partitions.

The remote mirrors the local layout: `objects/<stage>/<key>/` (manifest + artifact-level files)
and `partitions/<stage>/<pkey>/`. An artifact's parts are not duplicated under its object dir;
pull fetches missing partitions and hard-links them, as a local commit does. The manifest is
uploaded last, so a half-finished push is invisible to pullers.

A remote is untrusted: a pulled manifest may only name plain relative paths inside its own
artifact, no entry may be a symlink, and every byte is checked against its digest before the
local commit. Error messages never contain credentials (see `redact`).
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

from .digest import bytes_digest, file_digest
from .manifest import (MANIFEST, StoreError, UnsafeManifestError, check_artifact_manifest,
                       check_partition_manifest)
from .store import Store

MAX_MANIFEST_BYTES = 512 << 20
_SECRET_ENV = ("AWS_SECRET_ACCESS_KEY", "AWS_ACCESS_KEY_ID", "AWS_SESSION_TOKEN",
               "GOOGLE_APPLICATION_CREDENTIALS", "AZURE_STORAGE_KEY", "AZURE_STORAGE_SAS_TOKEN")
_USERINFO = re.compile(r"(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*://)[^/@\s]+@")
_SECRET_QUERY = re.compile(
    r"(?P<k>[?&;][^=&\s]*(?:key|token|secret|signature|credential|password|sig)[^=&\s]*=)[^&\s]+",
    re.IGNORECASE)


class RemoteError(StoreError):
    """A remote operation failed; the message is already redacted."""


class CorruptRemoteError(RemoteError):
    """A pulled object does not match its manifest's digests."""


def redact(text: str) -> str:
    """Strip credentials from a message: URL user-info, secret query parameters, and the values
    of well-known credential environment variables wherever they appear."""
    text = _USERINFO.sub(r"\g<scheme>***@", text)
    text = _SECRET_QUERY.sub(r"\g<k>***", text)
    for name in _SECRET_ENV:
        value = os.environ.get(name)
        if value and len(value) >= 4:
            text = text.replace(value, "***")
    return text


def storage_options() -> dict[str, Any]:
    """Extra fsspec options from $PIPELINE_REMOTE_OPTIONS (JSON), e.g. an S3 endpoint."""
    raw = os.environ.get("PIPELINE_REMOTE_OPTIONS")
    if not raw:
        return {}
    try:
        opts = json.loads(raw)
    except ValueError:
        raise RemoteError("$PIPELINE_REMOTE_OPTIONS is not valid JSON") from None
    if not isinstance(opts, dict):
        raise RemoteError("$PIPELINE_REMOTE_OPTIONS must be a JSON object")
    return opts


class Remote:
    """A remote store at an fsspec URL."""

    def __init__(self, url: str) -> None:
        import fsspec

        self.url = url
        self.display = redact(url)
        # User-info in the URL (user:secret@) is scrubbed from every message, even where a
        # backend echoes it back without the scheme.
        m = re.match(r"[A-Za-z][A-Za-z0-9+.-]*://([^/@\s]+)@", url)
        self._userinfo = m.group(1) if m else None
        try:
            self.fs, base = fsspec.core.url_to_fs(url, **storage_options())
        except Exception as e:  # noqa: BLE001 - any backend error becomes a clear, redacted one
            raise RemoteError(redact(f"remote {self.display}: {type(e).__name__}: {e}").replace(
                url, self.display)) from None
        self.base = base.rstrip("/")

    # -- helpers ----------------------------------------------------------------------------
    def _path(self, *parts: str) -> str:
        return "/".join((self.base, *parts))

    def _call(self, what: str, fn, *args, **kwargs):  # noqa: ANN001, ANN202
        try:
            return fn(*args, **kwargs)
        except StoreError:
            raise
        except Exception as e:  # noqa: BLE001
            raise RemoteError(self._scrub(f"remote {self.display}: {what}: "
                                          f"{type(e).__name__}: {e}")) from None

    def _scrub(self, text: str) -> str:
        if self._userinfo:
            text = text.replace(self._userinfo, "***")
        return redact(text)

    def _exists(self, path: str) -> bool:
        return bool(self._call(f"checking {path}", self.fs.exists, path))

    def has(self, stage: str, key: str) -> bool:
        return self._exists(self._path("objects", stage, key, MANIFEST))

    def has_partition(self, stage: str, pkey: str) -> bool:
        return self._exists(self._path("partitions", stage, pkey, MANIFEST))

    def _read_manifest(self, dirpath: str, where: str) -> tuple[bytes, dict[str, Any]]:
        path = f"{dirpath}/{MANIFEST}"
        info = self._call(f"reading {where}", self.fs.info, path)
        if info.get("islink"):
            raise UnsafeManifestError(f"{where}: {MANIFEST} is a symlink; rejected")
        if (info.get("size") or 0) > MAX_MANIFEST_BYTES:
            raise UnsafeManifestError(f"{where}: manifest larger than {MAX_MANIFEST_BYTES} bytes")
        raw = self._call(f"reading {where}", self.fs.cat_file, path)
        try:
            return raw, json.loads(raw)
        except ValueError:
            raise UnsafeManifestError(f"{where}: manifest is not valid JSON") from None

    def _listing(self, dirpath: str, where: str) -> dict[str, dict[str, Any]]:
        """Relative path -> info of every entry under `dirpath`; symlinks are rejected."""
        found = self._call(f"listing {where}", self.fs.find, dirpath, detail=True, withdirs=True)
        out = {}
        for path, info in found.items():
            rel = path[len(dirpath):].lstrip("/") if path.startswith(dirpath) else path
            if info.get("islink") or info.get("type") == "link":
                raise UnsafeManifestError(f"{where}: {rel!r} is a symlink; rejected")
            out[rel] = info
        return out

    # -- pull -------------------------------------------------------------------------------
    def _download(self, dirpath: str, files: dict[str, Any], dest: Path, where: str) -> None:
        listing = self._listing(dirpath, where)
        for rel in files:
            info = listing.get(rel)
            if info is None:
                raise CorruptRemoteError(f"{where}: file {rel!r} missing on the remote")
            if info.get("type") != "file":
                raise UnsafeManifestError(f"{where}: {rel!r} is not a regular file; rejected")
        rels = sorted(files)
        for rel in rels:
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            if not (dest / rel).resolve().is_relative_to(dest.resolve()):
                raise UnsafeManifestError(f"{where}: {rel!r} escapes the artifact; rejected")
        if rels:
            self._call(f"downloading {where}", self.fs.get,
                       [f"{dirpath}/{r}" for r in rels], [str(dest / r) for r in rels])
        for rel in rels:
            p = dest / rel
            if p.is_symlink() or not p.is_file():
                raise UnsafeManifestError(f"{where}: {rel!r} did not arrive as a regular file")
            if p.stat().st_size != files[rel]["size"] or file_digest(p) != files[rel]["digest"]:
                raise CorruptRemoteError(f"{where}: file {rel!r} does not match its manifest "
                                         "digest; the remote object is corrupt, pull rejected")

    def pull_partition(self, store: Store, stage: str, pkey: str) -> None:
        """Fetch one partition into the local partition store (verified)."""
        if store.has_partition(stage, pkey):
            return
        where = f"remote {self.display} partition {stage}/{pkey[:12]}"
        dirpath = self._path("partitions", stage, pkey)
        raw, m = self._read_manifest(dirpath, where)
        check_partition_manifest(m, stage, pkey, where)
        staging = store.staging(stage, pkey)
        try:
            self._download(dirpath, m["files"], staging.out, where)
            store.commit_pulled(staging, m, part=True)
        finally:
            store.discard(staging)

    def pull(self, store: Store, stage: str, key: str) -> dict[str, int]:
        """Fetch a whole artifact (and its missing partitions), verified, then commit it
        locally. Returns {"cached": n, "restored": n} over its partitions."""
        counts = {"cached": 0, "restored": 0}
        if store.has(stage, key):
            return counts
        where = f"remote {self.display} artifact {stage}/{key[:12]}"
        dirpath = self._path("objects", stage, key)
        raw, m = self._read_manifest(dirpath, where)
        check_artifact_manifest(m, stage, key, where)
        for entry in m.get("partitions", {}).values():
            if store.has_partition(stage, entry["key"]):
                counts["cached"] += 1
            else:
                self.pull_partition(store, stage, entry["key"])
                counts["restored"] += 1
        for name, entry in m.get("partitions", {}).items():
            local = store.partition_manifest(stage, entry["key"])
            if local.get("files") != entry["files"]:
                raise CorruptRemoteError(f"{where}: partition {name!r} differs from the "
                                         f"partition {entry['key'][:12]} it names; pull rejected")
        staging = store.staging(stage, key)
        try:
            store.link_partitions(staging, {n: e["key"] for n, e in m["partitions"].items()})
            self._download(dirpath, m.get("files", {}), staging.out, where)
            store.commit_pulled(staging, m, part=False)
        finally:
            store.discard(staging)
        return counts

    # -- push -------------------------------------------------------------------------------
    def _upload(self, src: Path, files: dict[str, Any], dirpath: str, manifest_path: Path,
                where: str) -> int:
        for rel, entry in files.items():  # never publish a corrupt local object
            if file_digest(src / rel) != entry["digest"]:
                raise StoreError(f"local {where}: file {rel!r} is corrupt (run `pipeline "
                                 "verify`); push refused")
        rels = sorted(files)
        for parent in sorted({f"{dirpath}/{r}".rpartition("/")[0] for r in rels} | {dirpath}):
            # Local-like filesystems need the directories; object stores ignore this.
            self._call(f"uploading {where}", self.fs.makedirs, parent, exist_ok=True)
        if rels:
            self._call(f"uploading {where}", self.fs.put,
                       [str(src / r) for r in rels], [f"{dirpath}/{r}" for r in rels])
        raw = manifest_path.read_bytes()
        self._call(f"uploading {where}", self.fs.pipe_file, f"{dirpath}/{MANIFEST}", raw)
        # Read the manifest back: the commit point must have landed intact.
        if bytes_digest(self._call(f"checking {where}", self.fs.cat_file,
                                   f"{dirpath}/{MANIFEST}")) != bytes_digest(raw):
            raise RemoteError(f"remote {self.display}: {where}: manifest changed in transit")
        return len(rels)

    def push_partition(self, store: Store, stage: str, pkey: str) -> int:
        if self.has_partition(stage, pkey):
            return 0
        src = store.partition_dir(stage, pkey)
        m = store.partition_manifest(stage, pkey)
        return self._upload(src, m["files"], self._path("partitions", stage, pkey),
                            src / MANIFEST, f"partition {stage}/{pkey[:12]}")

    def push(self, store: Store, stage: str, key: str) -> dict[str, int]:
        """Upload an artifact and its partitions unless already there. Returns counts."""
        if self.has(stage, key):
            return {"files": 0, "skipped": 1}
        m = store.manifest(stage, key)
        n = sum(self.push_partition(store, stage, e["key"])
                for e in m.get("partitions", {}).values())
        src = store.artifact_dir(stage, key)
        n += self._upload(src, m.get("files", {}), self._path("objects", stage, key),
                          src / MANIFEST, f"artifact {stage}/{key[:12]}")
        return {"files": n, "skipped": 0}
