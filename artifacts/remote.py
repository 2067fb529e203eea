"""Remotes on any fsspec URL (a plain directory, file://, s3://...): digest-verified, concurrent,
resumable push and pull of whole artifacts, of chosen partitions, and remote gc.

Layout (docs/store.md §8, decision 0180):

    files/<stage>/<64 hex>                  file bodies, named by their BLAKE2b digest
    packs/<stage>/<64 hex>                  small bodies end to end (decision 0181) ...
    packs/<stage>/<64 hex>.idx              ... and where each is in it, written after the pack
    partitions/<stage>/<pkey>/manifest.json a partition (its files are in files/<stage>/)
    objects/<stage>/<key>/manifest.json     an artifact: the commit point, uploaded last
    refs/<who>/<stage>.json                 the key each colleague (user@host) pushed last

A body's name is its content, so it is written once and never changes: two colleagues pushing
the same artifact at once can only both write the same bytes, a manifest is created only if
absent (S3 If-None-Match, a hard link on a directory remote) and only after every file it names
has landed, and an interrupted push resumes from one listing of `files/<stage>/` and
`packs/<stage>/`. Bodies up to PACK_FILE bytes travel in packs of up to PACK_FILES of them, so
a store of 20,000 Zarr chunks costs tens of requests, not 20,000: an object store's cost is per
request (decision 0181). A pack is named by the hash of its index, so it too is written once.

A remote is untrusted: a pulled manifest may only name plain relative paths inside its own
artifact, no entry may be a symlink, and every byte is checked against its digest before it is
kept. Error messages never contain credentials (see `redact`).
"""
from __future__ import annotations

import getpass
import hashlib
import json
import os
import re
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import FIRST_EXCEPTION, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .digest import DIGEST_ALGO, bytes_digest, canonical_json, file_digest
from .manifest import (KEY_RE, MANIFEST, StoreError, UnsafeManifestError, check_artifact_manifest,
                       check_name, check_partition_manifest)
from .store import Store

MAX_MANIFEST_BYTES = 512 << 20
BIG = 32 << 20          # files above this stream from disk (hashed alongside); smaller go in memory
DEFAULT_JOBS = 16       # concurrent transfers: enough to fill a wire with small files, bounded
PACK_FILE = 1 << 20     # bodies up to this size travel in packs (decision 0181) ...
PACK_FILES = 1024       # ... of at most this many bodies ($PIPELINE_REMOTE_PACK_FILES) ...
PACK_MIN = 64           # ... and at least this many, when there are enough to fill every job
PACK_BYTES = 64 << 20   # a pack (and a ranged read of one) holds at most this many bytes
PACK_GAP = 1 << 20      # pull reads neighbouring bodies of a pack in one range across this gap
_HEX = re.compile(r"[0-9a-f]{64}")
_IDX = re.compile(r"([0-9a-f]{64})\.idx")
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


def pusher() -> str:
    """This colleague's name in `refs/<who>/`: $PIPELINE_REMOTE_NAME, else user@host."""
    name = os.environ.get("PIPELINE_REMOTE_NAME")
    if not name:
        try:
            user = getpass.getuser()
        except (KeyError, OSError):
            user = "user"
        name = f"{user}@{socket.gethostname()}"
    name = re.sub(r"[^A-Za-z0-9_.@+-]", "_", name)[:128].lstrip(".") or "user"
    return name


def _hex(digest: str) -> str:
    return digest.partition(":")[2]


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _mtime(info: Mapping[str, Any]) -> float | None:
    """Modification time (epoch s) from an fsspec info dict of any backend."""
    for k in ("LastModified", "mtime", "last_modified", "updated", "created"):
        v = info.get(k)
        if isinstance(v, (int, float)):
            return float(v)
        if isinstance(v, datetime):
            return v.timestamp()
        if isinstance(v, str):
            try:
                return datetime.fromisoformat(v.replace("Z", "+00:00")).timestamp()
            except ValueError:
                continue
    return None


@dataclass
class Stats:
    """What a push or pull moved (for the CLI's summary and the benchmark)."""

    files: int = 0
    bytes: int = 0
    skipped_files: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, n_bytes: int, n_files: int = 1) -> None:
        with self.lock:
            self.files += n_files
            self.bytes += n_bytes


@dataclass(frozen=True)
class Upload:
    src: Path
    digest: str
    size: int


@dataclass(frozen=True)
class Packed:
    """Where a body is inside a pack on the remote."""

    pack: str      # the pack's hex name
    offset: int
    size: int


class Remote:
    """A remote store at an fsspec URL; `jobs` bounds concurrent transfers."""

    def __init__(self, url: str, jobs: int | None = None,
                 pack_files: int | None = None) -> None:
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
        protocol = self.fs.protocol if isinstance(self.fs.protocol, tuple) else (self.fs.protocol,)
        self.local = bool({"file", "local"} & set(protocol))
        env_jobs = os.environ.get("PIPELINE_REMOTE_JOBS")
        self.jobs = max(1, jobs or (int(env_jobs) if env_jobs and env_jobs.isdigit() else DEFAULT_JOBS))
        env_pack = os.environ.get("PIPELINE_REMOTE_PACK_FILES")
        self.pack_files = max(1, pack_files or (int(env_pack) if env_pack and env_pack.isdigit()
                                                else PACK_FILES))
        self.stats = Stats()
        self._made: set[str] = set()
        self._packed: dict[str, dict[str, Packed]] = {}  # stage -> digest hex -> where

    # -- paths and calls --------------------------------------------------------------------
    def _path(self, *parts: str) -> str:
        return "/".join((self.base, *parts))

    def body_path(self, stage: str, digest: str) -> str:
        return self._path("files", stage, _hex(digest))

    def pack_path(self, stage: str, pack: str) -> str:
        return self._path("packs", stage, pack)

    def _manifest_path(self, kind: str, stage: str, key: str) -> str:
        return self._path(kind, stage, key, MANIFEST)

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
        self.fs.invalidate_cache()  # another process may have written since
        return bool(self._call(f"checking {path}", self.fs.exists, path))

    def _makedirs(self, path: str) -> None:
        """Local-like filesystems need directories; object stores need nothing."""
        if self.local and path not in self._made:
            self._call(f"creating {path}", self.fs.makedirs, path, exist_ok=True)
            self._made.add(path)

    def _listing(self, dirpath: str) -> dict[str, dict[str, Any]]:
        """Relative path -> info of every file under `dirpath` (one listing; {} if absent)."""
        self.fs.invalidate_cache()
        try:
            found = self.fs.find(dirpath, detail=True)
        except FileNotFoundError:
            return {}
        except Exception as e:  # noqa: BLE001
            raise RemoteError(self._scrub(f"remote {self.display}: listing {dirpath}: "
                                          f"{type(e).__name__}: {e}")) from None
        out = {}
        for path, info in found.items():
            rel = path[len(dirpath):].lstrip("/") if path.startswith(dirpath) else path
            out[rel] = info
        return out

    def _parallel(self, tasks: Iterable[Callable[[], Any]]) -> list[Any]:
        """Run `tasks` on at most `jobs` threads; the first failure cancels the rest."""
        tasks = list(tasks)
        if len(tasks) <= 1:
            return [t() for t in tasks]
        with ThreadPoolExecutor(min(self.jobs, len(tasks)), thread_name_prefix="remote") as ex:
            futures: list[Future] = [ex.submit(t) for t in tasks]
            done, _ = wait(futures, return_when=FIRST_EXCEPTION)
            for f in done:
                if f.exception() is not None:
                    for g in futures:
                        g.cancel()
                    raise f.exception()  # type: ignore[misc]
            return [f.result() for f in futures]

    # -- presence ---------------------------------------------------------------------------
    def has(self, stage: str, key: str) -> bool:
        return self._exists(self._manifest_path("objects", stage, key))

    def has_partition(self, stage: str, pkey: str) -> bool:
        return self._exists(self._manifest_path("partitions", stage, pkey))

    # -- reading ----------------------------------------------------------------------------
    def _read_manifest(self, path: str, where: str) -> dict[str, Any]:
        if self.local:
            info = self._call(f"reading {where}", self.fs.info, path)
            if info.get("islink"):
                raise UnsafeManifestError(f"{where}: {MANIFEST} is a symlink; rejected")
        try:
            raw = self.fs.cat_file(path, start=0, end=MAX_MANIFEST_BYTES + 1)
        except FileNotFoundError:
            raise RemoteError(f"{where}: not on the remote") from None
        except Exception as e:  # noqa: BLE001
            raise RemoteError(self._scrub(f"remote {self.display}: reading {where}: "
                                          f"{type(e).__name__}: {e}")) from None
        if len(raw) > MAX_MANIFEST_BYTES:
            raise UnsafeManifestError(f"{where}: manifest larger than {MAX_MANIFEST_BYTES} bytes")
        try:
            return json.loads(raw)
        except ValueError:
            raise UnsafeManifestError(f"{where}: manifest is not valid JSON") from None

    def manifest(self, stage: str, key: str) -> dict[str, Any]:
        """The remote artifact manifest, checked (paths, names, stage and key)."""
        where = f"remote {self.display} artifact {stage}/{key[:12]}"
        m = self._read_manifest(self._manifest_path("objects", stage, key), where)
        return check_artifact_manifest(m, stage, key, where)

    def partition_manifest(self, stage: str, pkey: str) -> dict[str, Any]:
        where = f"remote {self.display} partition {stage}/{pkey[:12]}"
        m = self._read_manifest(self._manifest_path("partitions", stage, pkey), where)
        return check_partition_manifest(m, stage, pkey, where)

    # -- packs ----------------------------------------------------------------------------
    def _read_index(self, stage: str, pack: str, pack_size: int) -> dict[str, Packed]:
        """Digest hex -> where, from one pack's index. An unreadable or inconsistent index is
        ignored (its bodies count as absent: a push re-sends them, a pull reports them
        missing); the bytes themselves are checked against their digests when read."""
        try:
            raw = self.fs.cat_file(f"{self.pack_path(stage, pack)}.idx", start=0,
                                   end=MAX_MANIFEST_BYTES + 1)
            bodies = json.loads(raw)["bodies"]
            out = {}
            for h, (offset, size) in bodies.items():
                ok = (_HEX.fullmatch(h) and type(offset) is int and type(size) is int
                      and 0 <= offset and 0 <= size and offset + size <= pack_size)
                if not ok:
                    return {}
                out[h] = Packed(pack, offset, size)
            return out
        except FileNotFoundError:
            return {}  # removed since the listing (gc)
        except (ValueError, TypeError, KeyError, AttributeError, UnicodeDecodeError):
            return {}
        except Exception as e:  # noqa: BLE001
            raise RemoteError(self._scrub(f"remote {self.display}: reading pack index "
                                          f"{stage}/{pack[:12]}: {type(e).__name__}: {e}")) from None

    def _locations(self, stage: str, refresh: bool = False) -> dict[str, Packed]:
        """Digest hex -> where, for every pack of `stage` whose index landed: one listing of
        `packs/<stage>/` and one read per index, cached on this Remote."""
        if refresh or stage not in self._packed:
            listing = self._listing(self._path("packs", stage))
            indexed = [(m.group(1), int(listing[m.group(1)].get("size") or 0))
                       for rel in sorted(listing)
                       if (m := _IDX.fullmatch(rel)) and m.group(1) in listing]
            found: dict[str, Packed] = {}
            for part in self._parallel(lambda h=h, n=n: self._read_index(stage, h, n)
                                       for h, n in indexed):
                for digest, at in part.items():
                    found.setdefault(digest, at)
            self._packed[stage] = found
        return self._packed[stage]

    def _locate(self, stage: str, hexes: Iterable[str]) -> dict[str, Packed]:
        """Like `_locations`, re-listed once if a body is not in the cached one (another
        colleague may have pushed since)."""
        cached = stage in self._packed
        found = self._locations(stage)
        if cached and any(h not in found for h in hexes):
            found = self._locations(stage, refresh=True)
        return found

    def _read_span(self, stage: str, pack: str,
                   members: list[tuple[Packed, Mapping[str, Any], str]]) -> list[bytes]:
        """Bodies of one pack (sorted by offset) in one ranged read, each checked against its
        manifest entry before it is returned."""
        path, first = self.pack_path(stage, pack), members[0][2]
        if self.local and self._call(f"reading {first}", self.fs.info, path).get("islink"):
            raise UnsafeManifestError(f"{first}: its pack {pack[:12]}… is a symlink on the "
                                      "remote; rejected")
        start = members[0][0].offset
        end = max(at.offset + at.size for at, _e, _w in members)
        try:
            data = self.fs.cat_file(path, start=start, end=end)
        except FileNotFoundError:
            raise CorruptRemoteError(f"{first}: its pack {self.display}/packs/{stage}/"
                                     f"{pack[:12]}… is missing on the remote") from None
        except Exception as e:  # noqa: BLE001
            raise RemoteError(self._scrub(f"remote {self.display}: reading {first}: "
                                          f"{type(e).__name__}: {e}")) from None
        out = []
        for at, entry, where in members:
            body = data[at.offset - start:at.offset - start + at.size]
            if len(body) != entry["size"] or bytes_digest(body) != entry["digest"]:
                raise CorruptRemoteError(f"{where}: does not match its manifest digest (in pack "
                                         f"{stage}/{pack[:12]}…); the remote object is corrupt, "
                                         "refused")
            out.append(body)
        return out

    def read_bytes(self, stage: str, entry: Mapping[str, Any], where: str) -> bytes:
        """One file body (from its pack or its own object), checked against its manifest
        entry before it is returned."""
        if entry["size"] == 0 and entry["digest"] == bytes_digest(b""):
            return b""  # nothing to fetch (and S3 refuses a range over an empty object)
        h = _hex(entry["digest"])
        at = self._locate(stage, [h]).get(h)
        if at is not None:
            return self._read_span(stage, at.pack, [(at, entry, where)])[0]
        return self._read_loose(stage, entry, where)

    def _read_loose(self, stage: str, entry: Mapping[str, Any], where: str) -> bytes:
        """A body stored as its own object (`files/<stage>/<hex>`), checked."""
        if entry["size"] == 0 and entry["digest"] == bytes_digest(b""):
            return b""
        path = self.body_path(stage, entry["digest"])
        if self.local and self._call(f"reading {where}", self.fs.info, path).get("islink"):
            raise UnsafeManifestError(f"{where}: is a symlink on the remote; rejected")
        try:
            data = self.fs.cat_file(path, start=0)  # a ranged GET: no HEAD for the size first
        except FileNotFoundError:
            raise CorruptRemoteError(f"{where}: missing on the remote "
                                     f"({self.display}/files/{stage}/{_hex(entry['digest'])[:12]}…)"
                                     ) from None
        except Exception as e:  # noqa: BLE001
            raise RemoteError(self._scrub(f"remote {self.display}: reading {where}: "
                                          f"{type(e).__name__}: {e}")) from None
        if len(data) != entry["size"] or bytes_digest(data) != entry["digest"]:
            raise CorruptRemoteError(f"{where}: does not match its manifest digest; the remote "
                                     "object is corrupt, refused")
        return data

    def _fetch(self, stage: str, entry: Mapping[str, Any], dests: list[Path], where: str) -> None:
        """Download one body to every path in `dests`, verified before it is kept."""
        if entry["size"] <= BIG:
            data = self._read_loose(stage, entry, where)
            for dest in dests:
                with open(dest, "xb") as f:
                    f.write(data)
        else:
            path = self.body_path(stage, entry["digest"])
            if self.local and self._call(f"reading {where}", self.fs.info, path).get("islink"):
                raise UnsafeManifestError(f"{where}: is a symlink on the remote; rejected")
            try:
                self.fs.get_file(path, str(dests[0]))
            except FileNotFoundError:
                raise CorruptRemoteError(f"{where}: missing on the remote") from None
            except Exception as e:  # noqa: BLE001
                raise RemoteError(self._scrub(f"remote {self.display}: downloading {where}: "
                                              f"{type(e).__name__}: {e}")) from None
            p = dests[0]
            if p.is_symlink() or p.stat().st_size != entry["size"] or file_digest(p) != entry["digest"]:
                raise CorruptRemoteError(f"{where}: does not match its manifest digest; the "
                                         "remote object is corrupt, refused")
            for dest in dests[1:]:
                os.link(p, dest)
        self.stats.add(entry["size"] * len(dests))

    # -- pull -------------------------------------------------------------------------------
    def _download(self, stage: str, jobs: list[tuple[Path, dict[str, Any], str]]) -> None:
        """(destination root, files, where) -> every file fetched into its root, verified."""
        by_digest: dict[str, tuple[dict[str, Any], list[Path], str]] = {}
        for root, files, where in jobs:
            resolved = root.resolve()
            for rel, entry in sorted(files.items()):
                dest = root / rel
                dest.parent.mkdir(parents=True, exist_ok=True)
                if not dest.resolve().is_relative_to(resolved):
                    raise UnsafeManifestError(f"{where}: {rel!r} escapes the artifact; rejected")
                slot = by_digest.setdefault(entry["digest"], (entry, [], f"{where} file {rel!r}"))
                if slot[0]["size"] != entry["size"]:
                    raise UnsafeManifestError(f"{where}: {rel!r} has two sizes for one digest")
                slot[1].append(dest)
        empty = bytes_digest(b"")
        wanted = [h for h, (e, _d, _w) in by_digest.items() if e["digest"] != empty]
        located = self._locate(stage, (_hex(d) for d in wanted)) if wanted else {}
        loose, spans = [], []
        by_pack: dict[str, list[tuple[Packed, Mapping[str, Any], str, list[Path]]]] = {}
        for digest, (entry, dests, where) in by_digest.items():
            at = located.get(_hex(digest)) if digest != empty else None
            if at is None:
                loose.append((entry, dests, where))
            else:
                by_pack.setdefault(at.pack, []).append((at, entry, where, dests))
        for pack, members in by_pack.items():  # neighbours in one ranged read
            members.sort(key=lambda m: m[0].offset)
            span, end = [members[0]], members[0][0].offset + members[0][0].size
            for m in members[1:]:
                at = m[0]
                if at.offset > end + PACK_GAP or at.offset + at.size - span[0][0].offset > PACK_BYTES:
                    spans.append((pack, span))
                    span, end = [m], at.offset + at.size
                else:
                    span.append(m)
                    end = max(end, at.offset + at.size)
            spans.append((pack, span))

        def fetch_span(pack: str, span: list) -> None:  # noqa: ANN001
            bodies = self._read_span(stage, pack, [(at, e, w) for at, e, w, _d in span])
            for (_at, entry, _w, dests), body in zip(span, bodies):
                for dest in dests:
                    with open(dest, "xb") as f:
                        f.write(body)
                self.stats.add(entry["size"] * len(dests))
        self._parallel([*(lambda p=p, sp=sp: fetch_span(p, sp) for p, sp in spans),
                        *(lambda e=e, d=d, w=w: self._fetch(stage, e, d, w) for e, d, w in loose)])

    def pull_partition(self, store: Store, stage: str, pkey: str) -> None:
        """Fetch one partition into the local partition store (verified)."""
        self._pull_partitions(store, stage, [pkey])

    def _pull_partitions(self, store: Store, stage: str, pkeys: list[str],
                         expected: Mapping[str, Mapping[str, Any]] | None = None) -> None:
        """Fetch partitions (their manifests concurrently, then all their files in one pool),
        committing each locally. `expected`: pkey -> the artifact manifest's entry."""
        pkeys = [k for k in dict.fromkeys(pkeys) if not store.has_partition(stage, k)]
        if not pkeys:
            return
        manifests = self._parallel(lambda k=k: self.partition_manifest(stage, k) for k in pkeys)
        if expected is not None:
            # Pulling an artifact, its manifest decides. A partition key is the hash of the
            # partition's recipe, so every manifest of it has the same recipe; only a stage
            # that is not bit-deterministic (two colleagues' GPUs) gives other bytes, and then
            # the files and summary the artifact names are the ones to take (their bodies
            # landed before the artifact manifest did).
            manifests = [m if m["files"] == expected[k]["files"] else
                         {**m, "files": expected[k]["files"], "summary": expected[k].get("summary")}
                         for k, m in zip(pkeys, manifests)]
        stagings = [store.staging(stage, k) for k in pkeys]
        try:
            self._download(stage, [(s.out, m["files"],
                                    f"remote {self.display} partition {stage}/{m['partition']}")
                                   for s, m in zip(stagings, manifests)])
            for s, m in zip(stagings, manifests):
                store.commit_pulled(s, m, part=True)
        finally:
            for s in stagings:
                store.discard(s)

    def pull(self, store: Store, stage: str, key: str,
             partitions: Iterable[str] | None = None) -> dict[str, int]:
        """Fetch an artifact (its missing partitions, then its own files), verified, and
        commit it locally. With `partitions` (names), fetch only those partitions and do not
        commit the artifact. Returns {"cached": n, "restored": n} over its partitions."""
        counts = {"cached": 0, "restored": 0}
        if store.has(stage, key):
            return counts
        where = f"remote {self.display} artifact {stage}/{key[:12]}"
        m = self.manifest(stage, key)
        entries = m.get("partitions", {})
        if partitions is not None and not entries:
            partitions = None  # an unpartitioned artifact comes whole
        names = list(entries) if partitions is None else select_partitions(entries, partitions, where)
        missing = []
        for name in names:
            if store.has_partition(stage, entries[name]["key"]):
                counts["cached"] += 1
            else:
                missing.append(entries[name]["key"])
                counts["restored"] += 1
        self._pull_partitions(store, stage, missing,
                              expected={entries[n]["key"]: entries[n] for n in names})
        for name in names:
            local = store.partition_manifest(stage, entries[name]["key"])
            if local.get("files") != entries[name]["files"]:
                raise CorruptRemoteError(
                    f"{where}: partition {name!r} differs from your local partition "
                    f"{entries[name]['key'][:12]} of the same key (the stage is not "
                    "bit-deterministic, or one copy is corrupt: run `pipeline verify`); pull "
                    "rejected")
        if partitions is not None:
            return counts
        staging = store.staging(stage, key)
        try:
            store.link_partitions(staging, {n: e["key"] for n, e in entries.items()})
            self._download(stage, [(staging.out, m.get("files", {}), where)])
            store.commit_pulled(staging, m, part=False)
        finally:
            store.discard(staging)
        return counts

    # -- push -------------------------------------------------------------------------------
    def _send(self, stage: str, up: Upload) -> None:
        """Upload one body under its digest, refusing a local file that does not match it."""
        path = self.body_path(stage, up.digest)
        target = f"{path}.tmp-{uuid.uuid4().hex[:12]}" if self.local else path
        corrupt = StoreError(f"local file {up.src} is corrupt (its digest differs from the "
                             "manifest; run `pipeline verify`); push refused")
        if up.size <= BIG:
            data = up.src.read_bytes()
            if len(data) != up.size or bytes_digest(data) != up.digest:
                raise corrupt
            self._call(f"uploading {up.src.name}", self.fs.pipe_file, target, data)
        else:
            # Hash alongside the upload (the wire, not the hash, sets the pace); a mismatch
            # removes the body before any manifest can name it.
            with ThreadPoolExecutor(1) as hasher:
                digest = hasher.submit(file_digest, up.src)
                self._call(f"uploading {up.src.name}", self.fs.put_file, str(up.src), target)
                if digest.result() != up.digest:
                    self._call(f"removing {target}", self.fs.rm_file, target)
                    raise corrupt
        if self.local:
            os.replace(target, path)  # a body appears whole or not at all
        self.stats.add(up.size)

    def _write(self, path: str, data: bytes, what: str) -> None:
        """Write a whole object (on a directory remote: a temp file renamed into place)."""
        if self.local:
            tmp = f"{path}.tmp-{uuid.uuid4().hex[:12]}"
            Path(tmp).write_bytes(data)
            os.replace(tmp, path)
        else:
            self._call(f"uploading {what}", self.fs.pipe_file, path, data)

    def _send_pack(self, stage: str, ups: list[Upload]) -> None:
        """Upload small bodies as one pack, then its index (the pack's commit point), refusing
        a local file that does not match its digest. The pack is named by its index's hash."""
        chunks, bodies, offset = [], {}, 0
        for up in ups:
            data = up.src.read_bytes()
            if len(data) != up.size or bytes_digest(data) != up.digest:
                raise StoreError(f"local file {up.src} is corrupt (its digest differs from the "
                                 "manifest; run `pipeline verify`); push refused")
            bodies[_hex(up.digest)] = [offset, up.size]
            chunks.append(data)
            offset += up.size
        index = canonical_json({"format": 1, "bodies": bodies}).encode()
        path = self.pack_path(stage, hashlib.blake2b(index, digest_size=32).hexdigest())
        self._write(path, b"".join(chunks), f"a pack of {len(ups)} files of {stage}")
        self._write(f"{path}.idx", index, f"a pack index of {stage}")
        self.stats.add(offset, len(ups))

    def _put_manifest(self, path: str, raw: bytes, where: str) -> bool:
        """Create `path` with `raw` unless it exists (then keep it). True if created."""
        self._makedirs(path.rpartition("/")[0])
        if self.local:
            tmp = f"{path}.tmp-{uuid.uuid4().hex[:12]}"
            Path(tmp).write_bytes(raw)
            try:
                os.link(tmp, path)  # exclusive and atomic
                return True
            except FileExistsError:
                return False
            finally:
                os.unlink(tmp)
        try:
            self.fs.pipe_file(path, raw, mode="create")
        except FileExistsError:
            return False
        except TypeError:  # a backend without exclusive create: check, then write
            if self._exists(path):
                return False
            self._call(f"uploading {where}", self.fs.pipe_file, path, raw)
        except Exception as e:  # noqa: BLE001
            raise RemoteError(self._scrub(f"remote {self.display}: uploading {where}: "
                                          f"{type(e).__name__}: {e}")) from None
        if bytes_digest(self._call(f"checking {where}", self.fs.cat_file, path)) != bytes_digest(raw):
            raise RemoteError(f"remote {self.display}: {where}: manifest changed in transit")
        return True

    def _present(self, stage: str) -> dict[str, int]:
        """Digest hex -> size of every body of `stage` on the remote: one listing of its
        files, one of its packs and one read per pack index."""
        found = self._listing(self._path("files", stage))
        present = {rel: int(info.get("size") or 0) for rel, info in found.items()
                   if _HEX.fullmatch(rel)}
        for h, at in self._locations(stage, refresh=True).items():
            present.setdefault(h, at.size)
        return present

    def _packs(self, ups: list[Upload]) -> list[list[Upload]]:
        """Small bodies in order, cut into packs: at most `pack_files` bodies and PACK_BYTES
        each, and enough packs to keep every job busy (not fewer than PACK_MIN bodies)."""
        per = min(self.pack_files, max(PACK_MIN, -(-len(ups) // self.jobs)))
        packs: list[list[Upload]] = []
        size = 0
        for up in ups:
            if not packs or len(packs[-1]) >= per or size + up.size > PACK_BYTES:
                packs.append([])
                size = 0
            packs[-1].append(up)
            size += up.size
        return packs

    def push(self, store: Store, stage: str, key: str,
             partitions: Iterable[str] | None = None) -> dict[str, int]:
        """Upload an artifact unless already there: the bodies the remote lacks (one listing),
        then partition manifests, then the artifact manifest. With `partitions` (names), upload
        only those partitions and no artifact manifest. Returns counts."""
        m = None
        if partitions is not None:
            m = store.manifest(stage, key)
            if not m.get("partitions"):
                partitions = None  # an unpartitioned artifact goes whole
        if partitions is None and self.has(stage, key):
            return {"files": 0, "bytes": 0, "skipped": 1}
        m = m or store.manifest(stage, key)
        entries = m.get("partitions", {})
        where = f"local artifact {stage}/{key[:12]}"
        names = list(entries) if partitions is None else select_partitions(entries, partitions, where)
        before = (self.stats.files, self.stats.bytes)
        self._upload_bodies(store, stage, key, m, names, whole=partitions is None)
        present_parts = {rel.partition("/")[0] for rel in
                         self._listing(self._path("partitions", stage)) if rel.endswith(MANIFEST)}
        todo = [n for n in names if entries[n]["key"] not in present_parts]
        self._parallel(lambda n=n: self._put_manifest(
            self._manifest_path("partitions", stage, entries[n]["key"]),
            (store.partition_dir(stage, entries[n]["key"]) / MANIFEST).read_bytes(),
            f"partition {stage}/{n}") for n in todo)
        if partitions is None:
            self._put_manifest(self._manifest_path("objects", stage, key),
                               (store.artifact_dir(stage, key) / MANIFEST).read_bytes(),
                               f"artifact {stage}/{key[:12]}")
        return {"files": self.stats.files - before[0], "bytes": self.stats.bytes - before[1],
                "skipped": 0}

    def _upload_bodies(self, store: Store, stage: str, key: str, m: Mapping[str, Any],
                       names: list[str], whole: bool) -> None:
        wanted: dict[str, Upload] = {}
        sources = [(store.partition_dir(stage, m["partitions"][n]["key"]),
                    m["partitions"][n]["files"]) for n in names]
        if whole:
            sources.append((store.artifact_dir(stage, key), m.get("files", {})))
        for root, files in sources:
            for rel, entry in files.items():
                wanted.setdefault(entry["digest"], Upload(root / rel, entry["digest"],
                                                          entry["size"]))
        present = self._present(stage)
        todo = [u for u in wanted.values() if present.get(_hex(u.digest)) != u.size]
        self.stats.skipped_files += len(wanted) - len(todo)
        small = [u for u in todo if u.size <= PACK_FILE]
        large = [u for u in todo if u.size > PACK_FILE]
        if large:
            self._makedirs(self._path("files", stage))
        if small:
            self._makedirs(self._path("packs", stage))
        self._parallel([*(lambda g=g: self._send_pack(stage, g) for g in self._packs(small)),
                        *(lambda u=u: self._send(stage, u) for u in large)])
        self._packed.pop(stage, None)  # what is where changed

    # -- refs -------------------------------------------------------------------------------
    def _ref_path(self, who: str, stage: str) -> str:
        return self._path("refs", who, f"{stage}.json")

    def write_ref(self, stage: str, key: str) -> bool:
        """Record `key` as this colleague's current `stage` on the remote (if it changed)."""
        path = self._ref_path(pusher(), stage)
        try:
            old = json.loads(self.fs.cat_file(path))
            if isinstance(old, dict) and old.get("key") == key:
                return False
        except FileNotFoundError:
            pass
        except (ValueError, UnicodeDecodeError):
            pass
        except Exception as e:  # noqa: BLE001
            raise RemoteError(self._scrub(f"remote {self.display}: reading ref {stage}: "
                                          f"{type(e).__name__}: {e}")) from None
        self._makedirs(path.rpartition("/")[0])
        body = canonical_json({"stage": stage, "key": key, "by": pusher(), "pushed": _now()})
        self._call(f"writing ref {stage}", self.fs.pipe_file, path, body.encode())
        return True

    def refs(self) -> list[tuple[str, str, str]]:
        """(who, stage, key) of every ref on the remote; unreadable refs are skipped."""
        out = []
        base = self._path("refs")
        for rel in sorted(self._listing(base)):
            who, _, name = rel.partition("/")
            if not name.endswith(".json") or "/" in name:
                continue
            try:
                ref = json.loads(self.fs.cat_file(f"{base}/{rel}"))
            except Exception:  # noqa: BLE001 - a broken ref keeps nothing alive
                continue
            if isinstance(ref, dict) and KEY_RE.fullmatch(str(ref.get("key", ""))):
                out.append((who, name[:-5], ref["key"]))
        return out

    # -- gc ---------------------------------------------------------------------------------
    def gc(self, older_than_s: float, dry_run: bool = True) -> list[dict[str, Any]]:
        """Remove what no ref of the remote reaches and is older than the cutoff.

        Kept: every artifact a ref names and, through the `inputs` of recipes, what it was made
        from; their partitions; every body a kept or young manifest names, and every pack that
        holds one (a pack goes whole or not at all); anything younger than the cutoff (a push
        in progress uploads bodies before its manifest). Manifests go first, so an artifact
        vanishes whole. Returns what was (dry run: would be) removed.
        """
        cutoff = time.time() - older_than_s
        listing = {kind: self._listing(self._path(kind)) for kind in ("objects", "partitions",
                                                                      "files", "packs")}
        manifests: dict[tuple[str, str, str], float | None] = {}
        for kind in ("objects", "partitions"):
            for rel, info in listing[kind].items():
                parts = rel.split("/")
                if len(parts) == 3 and parts[2] == MANIFEST:
                    manifests[(kind, parts[0], parts[1])] = _mtime(info)
        keep: set[tuple[str, str]] = set()
        todo = [(stage, key) for _who, stage, key in self.refs()]
        while todo:
            stage, key = todo.pop()
            if (stage, key) in keep or ("objects", stage, key) not in manifests:
                continue
            keep.add((stage, key))
            inputs = self.manifest(stage, key).get("recipe", {}).get("inputs", {})
            todo.extend((s, k) for s, k in inputs.items() if isinstance(k, str))

        def young(t: float | None) -> bool:
            return t is None or t > cutoff

        removed: list[dict[str, Any]] = []
        live: set[tuple[str, str]] = set()       # (stage, digest hex) named by what stays
        live_parts: set[tuple[str, str]] = set()
        for (kind, stage, key), t in sorted(manifests.items()):
            if kind != "objects":
                continue
            if (stage, key) in keep or young(t):
                m = self.manifest(stage, key)
                live.update((stage, _hex(e["digest"])) for e in m.get("files", {}).values())
                for entry in m.get("partitions", {}).values():
                    live_parts.add((stage, entry["key"]))
                    live.update((stage, _hex(e["digest"])) for e in entry["files"].values())
            else:
                removed.append({"kind": "artifact", "path": f"objects/{stage}/{key}",
                                "reason": "no ref reaches it"})
        for (kind, stage, pkey), t in sorted(manifests.items()):
            if kind != "partitions":
                continue
            if (stage, pkey) in live_parts or young(t):
                m = self.partition_manifest(stage, pkey)
                live.update((stage, _hex(e["digest"])) for e in m["files"].values())
            else:
                removed.append({"kind": "partition", "path": f"partitions/{stage}/{pkey}",
                                "reason": "in no kept artifact"})
        for rel, info in sorted(listing["files"].items()):
            stage, _, name = rel.partition("/")
            if (stage, name) not in live and not young(_mtime(info)):
                removed.append({"kind": "file", "path": f"files/{rel}", "size": info.get("size"),
                                "reason": "named by no kept manifest"})
        packs = listing["packs"]
        for rel, info in sorted(packs.items()):  # a pack goes whole, once none of it is live
            stage, _, name = rel.partition("/")
            if not _HEX.fullmatch(name) or young(_mtime(info)):
                continue
            bodies = (self._read_index(stage, name, int(info.get("size") or 0))
                      if f"{rel}.idx" in packs else {})
            if not any((stage, h) in live for h in bodies):
                removed.append({"kind": "pack", "path": f"packs/{rel}", "size": info.get("size"),
                                "reason": "holds no body a kept manifest names"})
        if not dry_run:
            for r in removed:  # manifests before bodies, a pack's index before the pack
                path = self._path(r["path"])
                if r["kind"] == "pack":
                    if f"{r['path'][len('packs/'):]}.idx" in packs:
                        self._call(f"removing {r['path']}.idx", self.fs.rm_file, f"{path}.idx")
                    self._call(f"removing {r['path']}", self.fs.rm_file, path)
                elif r["kind"] == "file":
                    self._call(f"removing {r['path']}", self.fs.rm_file, path)
                else:
                    self._call(f"removing {r['path']}", self.fs.rm_file, f"{path}/{MANIFEST}")
                    if self.local:
                        self._call(f"removing {r['path']}", self.fs.rm, path, recursive=True)
        return removed


def select_partitions(entries: Mapping[str, Any], names: Iterable[str], where: str) -> list[str]:
    """The requested partition names, each checked to exist in the artifact."""
    out = []
    for name in names:
        check_name(name, "partition name", where)
        if name not in entries:
            have = ", ".join(list(entries)[:20]) + (" …" if len(entries) > 20 else "")
            raise StoreError(f"{where}: no partition {name!r} (it has: {have or 'none'})")
        out.append(name)
    return list(dict.fromkeys(out))


__all__ = ["Remote", "RemoteError", "CorruptRemoteError", "redact", "storage_options", "pusher",
           "select_partitions", "DIGEST_ALGO"]
