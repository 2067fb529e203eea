"""The local store: layout, staging and atomic commit, partitions, refs, verify and gc.

The normative description is docs/store.md; this module implements it. In short: a writer
fills `staging/<stage>/<id>/out/`, writes `manifest.json` last, and renames `out/` to
`objects/<stage>/<key>/`. An artifact exists iff its manifest exists, so a reader never sees
half an artifact and a killed writer leaves only staging debris.
"""
from __future__ import annotations

import errno
import os
import shutil
import stat
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from schemas.base import SCHEMA_VERSION

from .digest import digest_tree, file_digest, tree_files
from .fsutil import atomic_write_text, fsync_dir, read_json, rmtree, write_json
from .locks import Lock, identity, lock_is_stale, owner_alive, read_lock
from .manifest import (MANIFEST, KEY_RE, DamagedArtifactError, StoreError, UnsafeManifestError,
                       check_artifact_manifest, check_partition_manifest)
from .view import Artifact

DEFAULT_ROOT = ".pipeline"


def now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


@dataclass
class Staging:
    """A private directory a writer fills; `out` becomes the artifact on commit."""

    dir: Path
    stage: str
    key: str

    @property
    def out(self) -> Path:
        return self.dir / "out"


def _make_read_only(root: Path) -> None:
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            p = os.path.join(dirpath, name)
            os.chmod(p, os.stat(p).st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def link_tree(src: Path, dst: Path, skip: frozenset[str] = frozenset({MANIFEST})) -> None:
    """Hard-link every file of `src` into `dst` (no copy, no symlink). Falls back to a copy
    only where the filesystem refuses hard links."""
    for rel in tree_files(src):
        if rel in skip:
            continue
        target = dst / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(src / rel, target)
        except OSError:
            shutil.copy2(src / rel, target)


class Store:
    """A store rooted at `root` (created on first write)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root).absolute()

    # -- layout -----------------------------------------------------------------------------
    def artifact_dir(self, stage: str, key: str) -> Path:
        return self.root / "objects" / stage / key

    def partition_dir(self, stage: str, pkey: str) -> Path:
        return self.root / "partitions" / stage / pkey

    def scratch_dir(self, stage: str, key: str, fresh: bool = False) -> Path:
        """A directory that survives crashes of the same recipe key (deleted on commit).
        `fresh` (a forced run) empties it first: nothing of an earlier try is resumed."""
        p = self.root / "scratch" / stage / key
        if fresh:
            rmtree(p)
        p.mkdir(parents=True, exist_ok=True)
        return p

    def lock(self, stage: str, key: str) -> Lock:
        return Lock(self.root / "locks" / stage / f"{key}.lock")

    def log_path(self, stage: str, key: str) -> Path:
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
        p = self.root / "logs" / f"{stamp}-{stage}-{key[:12]}-{os.getpid()}.log"
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def write_log(self, stage: str, key: str, text: str) -> Path:
        """Write a stage's failure log; where the store cannot take it (read-only, full), to
        the temp directory instead, so the failure is still reported. Returns the path."""
        try:
            log = self.log_path(stage, key)
            atomic_write_text(log, text)
        except OSError:
            log = Path(tempfile.gettempdir()) / f"pipeline-{stage}-{key[:12]}-{os.getpid()}.log"
            log.write_text(text)
        return log

    @property
    def code_cache(self) -> Path:
        return self.root / "cache" / "code.json"

    # -- reading ----------------------------------------------------------------------------
    def has(self, stage: str, key: str) -> bool:
        """Committed? A presence check only: a no-op run never reads file contents."""
        return (self.artifact_dir(stage, key) / MANIFEST).is_file()

    def has_partition(self, stage: str, pkey: str) -> bool:
        return (self.partition_dir(stage, pkey) / MANIFEST).is_file()

    def manifest(self, stage: str, key: str) -> dict[str, Any]:
        path = self.artifact_dir(stage, key) / MANIFEST
        try:
            return read_json(path)
        except FileNotFoundError:
            raise StoreError(f"artifact {stage}/{key[:12]} is not in the store {self.root}") from None
        except ValueError as e:
            raise StoreError(f"{path}: unreadable manifest ({e})") from None

    def partition_manifest(self, stage: str, pkey: str) -> dict[str, Any]:
        return read_json(self.partition_dir(stage, pkey) / MANIFEST)

    def load(self, stage: str, key: str) -> Artifact:
        return Artifact(stage, key, self.artifact_dir(stage, key), self.manifest(stage, key))

    def check_files(self, artifact: Artifact) -> None:
        """Every file the manifest lists exists with its size: one stat each, no hashing (that
        is `verify`). A stage about to read `artifact` calls this, so damage stops the run
        naming the artifact and the file instead of surfacing as a wrong value downstream."""
        m = artifact.manifest
        files = [(rel, e) for rel, e in m.get("files", {}).items()]
        for pname, entry in m.get("partitions", {}).items():
            files += [(f"parts/{pname}/{rel}", e) for rel, e in entry.get("files", {}).items()]
        for rel, entry in files:
            try:
                size = os.stat(artifact.path / rel).st_size
            except FileNotFoundError:
                problem = "is missing"
            else:
                if size == entry.get("size"):
                    continue
                problem = f"has {size} bytes, the manifest says {entry.get('size')}"
            raise DamagedArtifactError(
                f"artifact {artifact.stage}/{artifact.key[:12]} is damaged: {rel} {problem} "
                f"({artifact.path / rel}); recompute it with `pipeline run --force --only "
                f"{artifact.stage}` (same -c/-s options), then check with `pipeline verify`")

    def artifacts(self) -> Iterator[tuple[str, str]]:
        """(stage, key) of every committed artifact."""
        yield from self._entries(self.root / "objects")

    def partitions(self) -> Iterator[tuple[str, str]]:
        yield from self._entries(self.root / "partitions")

    @staticmethod
    def _entries(base: Path) -> Iterator[tuple[str, str]]:
        if not base.is_dir():
            return
        for sdir in sorted(base.iterdir()):
            for kdir in sorted(sdir.iterdir()) if sdir.is_dir() else ():
                if (kdir / MANIFEST).is_file():
                    yield sdir.name, kdir.name

    # -- refs -------------------------------------------------------------------------------
    def ref_path(self, stage: str) -> Path:
        return self.root / "refs" / f"{stage}.json"

    def read_ref(self, stage: str) -> dict[str, Any] | None:
        try:
            return read_json(self.ref_path(stage))
        except (FileNotFoundError, ValueError):
            return None

    def write_ref(self, stage: str, key: str, recipe: dict[str, Any],
                  code_modules: Mapping[str, str], n_partitions: int | None = None) -> None:
        """Record `key` as the current artifact of `stage`, with the recipe that produced it
        (so `status` can explain what changed since)."""
        old = self.read_ref(stage)
        if old and old.get("key") == key and old.get("n_partitions") == n_partitions:
            return  # unchanged: a no-op run writes nothing
        try:
            write_json(self.ref_path(stage), {"stage": stage, "key": key, "recipe": recipe,
                                              "code_modules": dict(code_modules),
                                              "n_partitions": n_partitions, "updated": now_iso()})
        except OSError as e:
            # A ref only records "current" for status and gc: a cached run on a read-only (or
            # full) store still succeeds, saying what it could not record.
            print(f"note: {stage}: cannot update the ref {self.ref_path(stage)} "
                  f"({e.strerror}); `status` and `gc` will not see this run", file=sys.stderr)

    def refs(self) -> dict[str, dict[str, Any]]:
        base = self.root / "refs"
        out = {}
        for p in sorted(base.glob("*.json")) if base.is_dir() else ():
            ref = self.read_ref(p.stem)
            if ref:
                out[p.stem] = ref
        return out

    # -- writing ----------------------------------------------------------------------------
    def staging(self, stage: str, key: str) -> Staging:
        """A fresh staging directory owned by this process."""
        d = self.root / "staging" / stage / f"{key}.{uuid.uuid4().hex[:12]}"
        (d / "out").mkdir(parents=True)
        write_json(d / "owner.json", identity())
        return Staging(d, stage, key)

    def discard(self, staging: Staging) -> None:
        # Rename into the trash first: a writer killed halfway through deleting its staging dir
        # (owner.json already gone) would otherwise leave a dir that looks freshly created.
        try:
            trash = self._trash()
            os.rename(staging.dir, trash)
        except FileNotFoundError:
            return
        except OSError:  # no room even for the trash dir (a full disk): delete it in place
            trash = staging.dir
        rmtree(trash)

    def clean_staging(self, stage: str, key: str) -> int:
        """Remove this key's staging dirs left by dead writers; returns how many."""
        base = self.root / "staging" / stage
        n = 0
        for d in base.glob(f"{key}.*") if base.is_dir() else ():
            if not owner_alive(_owner(d)):
                rmtree(d)
                n += 1
        return n

    def _publish(self, staging: Staging, final: Path, manifest: dict[str, Any],
                 replace: bool = False) -> Path:
        write_json(staging.out / MANIFEST, manifest)  # last file written: the commit point
        _make_read_only(staging.out)
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists() and not (final / MANIFEST).is_file():
            rmtree(final)  # not an artifact (no manifest): cannot be produced by a commit
        try:
            os.rename(staging.out, final)
        except OSError as e:
            if not (final / MANIFEST).is_file():
                raise
            if replace:
                # A forced run replaces what is there (it may be damaged): move the old
                # artifact into the trash, then rename ours in. Readers see the old artifact,
                # briefly none (a waiting writer then takes the key's lock), then the new one.
                trash = self._trash()
                os.rename(final, trash)
                os.rename(staging.out, final)
                rmtree(trash)
            elif e.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                raise
            # else someone committed the same key first; the recipe makes both equal: keep theirs.
        fsync_dir(final.parent)
        self.discard(staging)
        return final

    def _trash(self) -> Path:
        trash = self.root / "staging" / ".trash" / uuid.uuid4().hex
        trash.parent.mkdir(parents=True, exist_ok=True)
        return trash

    def commit_partition(self, staging: Staging, name: str, recipe: dict[str, Any],
                         summary: dict[str, Any], replace: bool = False,
                         data: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Publish one partition at `partitions/<stage>/<pkey>/`; returns its manifest. `data`:
        the {file: identity} map of its source data, whose digest its recipe holds."""
        if (staging.out / MANIFEST).exists():
            raise StoreError(f"partition {staging.stage}/{name}: '{MANIFEST}' is a reserved name")
        manifest = {"schema_version": SCHEMA_VERSION, "stage": staging.stage, "key": staging.key,
                    "partition": name, "fingerprint": recipe.get("fingerprint"),
                    "recipe": recipe, "summary": summary, "created": now_iso(),
                    "files": digest_tree(staging.out)}
        if data is not None:
            manifest["data"] = dict(data)
        self._publish(staging, self.partition_dir(staging.stage, staging.key), manifest, replace)
        rmtree(self.root / "scratch" / staging.stage / staging.key)
        return manifest

    def link_partitions(self, staging: Staging, parts: Mapping[str, str]) -> None:
        """Hard-link committed partitions (name -> pkey) into `out/parts/<name>/`."""
        for name, pkey in parts.items():
            link_tree(self.partition_dir(staging.stage, pkey), staging.out / "parts" / name)

    def commit(self, staging: Staging, *, recipe: dict[str, Any], code_modules: Mapping[str, str],
               outputs: dict[str, Any], seconds: float,
               partitions: Mapping[str, str] | None = None,
               replace: bool = False) -> dict[str, Any]:
        """Publish `staging.out` as `objects/<stage>/<key>/`; returns the manifest. `replace`
        (a forced run) swaps out an artifact already committed under the key.

        `partitions` (name -> pkey) must already be linked into `out/parts/` (link_partitions);
        their file digests are taken from the partition manifests, not recomputed.
        """
        out = staging.out
        if (out / MANIFEST).exists():
            raise StoreError(f"stage {staging.stage!r} wrote '{MANIFEST}', a reserved name")
        part_entries: dict[str, Any] = {}
        for name, pkey in (partitions or {}).items():
            pm = self.partition_manifest(staging.stage, pkey)
            part_entries[name] = {"key": pkey, "fingerprint": pm.get("fingerprint"),
                                  "summary": pm.get("summary"), "files": pm["files"]}
        if (out / "parts").exists() and partitions is None:
            raise StoreError(f"stage {staging.stage!r} wrote 'parts/', reserved for partitions")
        files = digest_tree(out, skip_top=frozenset({"parts"}))
        manifest = {"schema_version": SCHEMA_VERSION, "stage": staging.stage, "key": staging.key,
                    "created": now_iso(), "seconds": round(seconds, 3), "recipe": recipe,
                    "code_modules": dict(code_modules), "outputs": outputs, "files": files,
                    "partitions": part_entries}
        self._publish(staging, self.artifact_dir(staging.stage, staging.key), manifest, replace)
        rmtree(self.root / "scratch" / staging.stage / staging.key)
        return manifest

    def commit_pulled(self, staging: Staging, manifest: dict[str, Any], part: bool) -> Path:
        """Publish a pulled artifact/partition whose files were verified against `manifest`."""
        final = (self.partition_dir if part else self.artifact_dir)(staging.stage, staging.key)
        return self._publish(staging, final, manifest)

    # -- verify -----------------------------------------------------------------------------
    def verify(self) -> dict[str, Any]:
        """Re-hash every committed file. Returns {"ok", "checked", "problems": [...]}, each
        problem naming the artifact (`<stage>/<key>`) and the file."""
        problems: list[dict[str, str]] = []
        seen: dict[tuple[int, int], str] = {}  # hard links: hash each inode once
        counts = {"artifacts": 0, "partitions": 0, "files": 0}

        def check(name: str, base: Path, files: dict[str, Any], extra_ok: set[str]) -> None:
            for rel, entry in files.items():
                p = base / rel
                counts["files"] += 1
                try:
                    st = p.lstat()
                except FileNotFoundError:
                    problems.append({"artifact": name, "file": rel, "problem": "missing"})
                    continue
                if not stat.S_ISREG(st.st_mode):
                    problems.append({"artifact": name, "file": rel, "problem": "not a regular file"})
                    continue
                ino = (st.st_dev, st.st_ino)
                digest = seen.get(ino) or file_digest(p)
                seen[ino] = digest
                if st.st_size != entry["size"] or digest != entry["digest"]:
                    problems.append({"artifact": name, "file": rel,
                                     "problem": f"digest mismatch (manifest {entry['digest'][:20]}…, "
                                                f"stored {digest[:20]}…)"})
            try:
                present = set(tree_files(base))
            except ValueError as e:
                problems.append({"artifact": name, "file": "", "problem": str(e)})
                return
            for rel in sorted(present - set(files) - extra_ok):
                problems.append({"artifact": name, "file": rel, "problem": "file not in manifest"})

        for stage, key in self.artifacts():
            counts["artifacts"] += 1
            base = self.artifact_dir(stage, key)
            name = f"{stage}/{key}"
            try:
                m = check_artifact_manifest(self.manifest(stage, key), stage, key, name)
            except StoreError as e:
                problems.append({"artifact": name, "file": MANIFEST, "problem": str(e)})
                continue
            allfiles = dict(m.get("files", {}))
            for pname, entry in m.get("partitions", {}).items():
                allfiles.update({f"parts/{pname}/{rel}": e for rel, e in entry["files"].items()})
            check(name, base, allfiles, {MANIFEST})
        for stage, pkey in self.partitions():
            counts["partitions"] += 1
            name = f"partitions/{stage}/{pkey}"
            try:
                m = check_partition_manifest(self.partition_manifest(stage, pkey), stage, pkey, name)
            except (StoreError, ValueError) as e:
                problems.append({"artifact": name, "file": MANIFEST, "problem": str(e)})
                continue
            check(name, self.partition_dir(stage, pkey), m["files"], {MANIFEST})
        return {"ok": not problems, "checked": counts, "problems": problems}

    # -- gc ---------------------------------------------------------------------------------
    def gc(self, older_than_s: float, dry_run: bool = False) -> list[dict[str, str]]:
        """Remove what no ref reaches and is older than the cutoff, plus debris of dead writers.

        Kept: every artifact a ref names and, transitively, the inputs in its recipe; every
        partition a kept artifact contains; anything younger than the cutoff (it may belong to
        a run in progress, e.g. partitions not yet finalised). Returns what was (or, with
        `dry_run`, would be) removed.
        """
        cutoff = time.time() - older_than_s
        removed: list[dict[str, str]] = []

        def drop(kind: str, path: Path, reason: str, atomic: bool = False) -> None:
            removed.append({"kind": kind, "path": str(path.relative_to(self.root)),
                            "reason": reason})
            if dry_run:
                return
            if atomic:  # vanish at once (a reader never sees a half-deleted artifact)
                trash = self.root / "staging" / ".trash" / uuid.uuid4().hex
                trash.parent.mkdir(parents=True, exist_ok=True)
                os.rename(path, trash)
                path = trash
            rmtree(path)

        keep: set[tuple[str, str]] = set()
        todo = [(s, r["key"]) for s, r in self.refs().items() if isinstance(r.get("key"), str)]
        while todo:
            stage, key = todo.pop()
            if (stage, key) in keep or not self.has(stage, key):
                continue
            keep.add((stage, key))
            inputs = self.manifest(stage, key).get("recipe", {}).get("inputs", {})
            todo.extend((s, k) for s, k in inputs.items() if isinstance(k, str))
        keep_parts: set[tuple[str, str]] = set()
        for stage, key in self.artifacts():
            d = self.artifact_dir(stage, key)
            if (stage, key) in keep or (d / MANIFEST).stat().st_mtime > cutoff:
                keep_parts.update((stage, e["key"]) for e in
                                  self.manifest(stage, key).get("partitions", {}).values())
            else:
                drop("artifact", d, "not reachable from any ref", atomic=True)
        for stage, pkey in self.partitions():
            d = self.partition_dir(stage, pkey)
            if (stage, pkey) not in keep_parts and (d / MANIFEST).stat().st_mtime <= cutoff:
                drop("partition", d, "in no kept artifact", atomic=True)
        for d in sorted((self.root / "staging").glob("*/*")):
            if d.parent.name == ".trash" or not owner_alive(_owner(d)):
                drop("staging", d, "left by a dead writer")
        for lock in sorted((self.root / "locks").glob("*/*.lock")):
            info = read_lock(lock)
            if lock_is_stale(lock, info) or (info and info.get("host") != identity()["host"]
                                             and lock.stat().st_mtime <= cutoff):
                drop("lock", lock, "owner is dead")
        for d in sorted((self.root / "scratch").glob("*/*")):
            lock = self.root / "locks" / d.parent.name / f"{d.name}.lock"
            if d.stat().st_mtime <= cutoff and not lock.exists():
                drop("scratch", d, "older than the cutoff, no run holds it")
        for log in sorted((self.root / "logs").glob("*.log")):
            if log.stat().st_mtime <= cutoff:
                drop("log", log, "older than the cutoff")
        return removed


def _owner(staging_dir: Path) -> dict[str, Any] | None:
    try:
        return read_json(staging_dir / "owner.json")
    except (FileNotFoundError, ValueError):
        # A writer killed before writing owner.json: debris once it is a little old.
        try:
            young = time.time() - staging_dir.stat().st_mtime < 10
        except FileNotFoundError:
            return None
        return identity() if young else None


def is_key(text: str) -> bool:
    return bool(KEY_RE.fullmatch(text))


__all__ = ["Store", "Staging", "StoreError", "UnsafeManifestError", "DamagedArtifactError",
           "DEFAULT_ROOT", "link_tree",
           "is_key"]
