"""Artifacts from a notebook, for the config in force, from the local store or straight from a
remote, without computing anything unless asked.

    from pipeline import api
    p = api.Pipeline("test")                       # a profile, a YAML file; overrides=[...]
    p.artifact("project").outputs                  # the current manifest, its path or remote
    ds = p.open_zarr("project", "38")              # xarray.Dataset, lazy (dask), dims + coords
    p.read_json("score", "scores.json"); p.read_jsonl("ingest", "parts/38/frames.jsonl")

The module-level functions (`api.open_zarr("project", "38", config="test")`) do the same. An
artifact absent from the local store is read from the remote (`remote=`, $PIPELINE_REMOTE, or
`remote:` in the config) file by file, each checked against its manifest digest as it is read;
a missing artifact raises `ArtifactMissing` naming the command that would produce it.
"""
from __future__ import annotations

import asyncio
import json
import os
from collections.abc import AsyncIterator, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from artifacts.remote import Remote
from artifacts.store import DEFAULT_ROOT, Store

from .errors import PipelineError


class ArtifactMissing(PipelineError, LookupError):
    """The config's artifact for a stage is neither in the local store nor on the remote."""


@dataclass(frozen=True)
class ArtifactRef:
    """A stage's artifact for the config: its manifest and where it lives."""

    stage: str
    key: str
    manifest: dict[str, Any]
    path: Path | None            # the local directory; None when it is read from the remote
    remote: str | None = None    # the remote's (redacted) URL when it is read from there

    @property
    def outputs(self) -> dict[str, Any]:
        return self.manifest.get("outputs", {})

    @property
    def partitions(self) -> list[str]:
        return list(self.manifest.get("partitions", {}))

    @property
    def files(self) -> list[str]:
        """Every stored file, partitions' under `parts/<name>/`."""
        out = list(self.manifest.get("files", {}))
        for name, entry in self.manifest.get("partitions", {}).items():
            out.extend(f"parts/{name}/{rel}" for rel in entry.get("files", {}))
        return sorted(out)


class Pipeline:
    """The artifacts of one config (profile name or YAML path, plus `-s`-style overrides)."""

    def __init__(self, config: str | os.PathLike[str] | None = None,
                 overrides: Iterable[str] = (), store: str | os.PathLike[str] | None = None,
                 remote: str | None = None) -> None:
        from artifacts.codehash import CodeHasher

        from .config import load_config
        from .plan import plan
        from .registry import load_table

        self._config_arg = None if config is None else str(config)
        self._overrides = list(overrides)
        self._store_arg = store
        table = load_table()
        self.loaded = load_config(None if config is None else Path(config), self._overrides,
                                  model=table.config_model, default=table.profile)
        self.store = Store(store or os.environ.get("PIPELINE_STORE") or DEFAULT_ROOT)
        self.plans = plan(self.loaded.config, table, CodeHasher(self.store.code_cache))
        url = remote or os.environ.get("PIPELINE_REMOTE") or self.loaded.remote
        self._remote_url = url
        self._remote: Remote | None = None

    @property
    def remote(self) -> Remote | None:
        if self._remote is None and self._remote_url:
            self._remote = Remote(self._remote_url)
        return self._remote

    # -- resolution -------------------------------------------------------------------------
    def key(self, stage: str) -> str:
        if stage not in self.plans:
            raise PipelineError(f"unknown or disabled stage {stage!r} "
                                f"(stages: {', '.join(self.plans)})")
        return self.plans[stage].key

    def command(self, *args: str) -> str:
        """The `pipeline` command line for this config (what a user would type)."""
        from .config import command_line

        return command_line(*args, config=self._config_arg, sets=self._overrides,
                            store=self._store_arg)

    def artifact(self, stage: str, compute: bool = False) -> ArtifactRef:
        """The config's artifact of `stage`: local if committed, else on the remote. With
        `compute=True` a missing one is produced (`pipeline run --until stage`) first."""
        key = self.key(stage)
        if self.store.has(stage, key):
            return ArtifactRef(stage, key, self.store.manifest(stage, key),
                               self.store.artifact_dir(stage, key))
        rem = self.remote
        if rem is not None and rem.has(stage, key):
            return ArtifactRef(stage, key, rem.manifest(stage, key), None, rem.display)
        if compute:
            self.run(until=stage)
            return self.artifact(stage)
        where = f"the store {self.store.root}" + (f" nor on the remote {rem.display}" if rem else "")
        raise ArtifactMissing(
            f"stage {stage!r} has no artifact for this config (key {key[:12]}) in {where}; "
            f"produce it with `{self.command('run', '--until', stage)}` (or, once a colleague "
            f"has pushed it, `{self.command('pull', '--only', stage)}`), or pass compute=True")

    def run(self, until: str) -> list[dict[str, Any]]:
        """Compute (or restore) `until` and what it needs, as `pipeline run --until` does."""
        from .plan import enabled_stages, select
        from .registry import load_table
        from .runner import Runner
        from .share import needed_with_remote

        graph = enabled_stages(self.loaded.config, load_table())
        to_run, needed = select(graph, until=until)
        keys = {n: p.key for n, p in self.plans.items()}
        needed = needed_with_remote(needed, graph, [until], keys, self.store, self.remote)
        runner = Runner(self.store, self.loaded.config, load_table(), self.plans,
                        remote=self.remote)
        return [r.as_json() for r in runner.run(to_run, needed)]

    def stage_inputs(self, stage: str) -> dict[str, Any]:
        """What `stage`'s `run` receives as `inputs`, exactly as the runner builds it (only the
        sequences it reads, data roots resolved): for running a stage's library code by hand,
        as `bench/` does. Every input must be committed in the local store."""
        from .registry import load_table
        from .runner import Runner

        return Runner(self.store, self.loaded.config, load_table(), self.plans)._inputs(
            self.plans[stage])

    # -- reading ----------------------------------------------------------------------------
    def _entry(self, ref: ArtifactRef, rel: str) -> dict[str, Any]:
        m = ref.manifest
        if rel in m.get("files", {}):
            return m["files"][rel]
        head, _, rest = rel.partition("/")
        if head == "parts":
            name, _, inner = rest.partition("/")
            part = m.get("partitions", {}).get(name)
            if part and inner in part.get("files", {}):
                return part["files"][inner]
        raise FileNotFoundError(f"artifact {ref.stage}/{ref.key[:12]} has no file {rel!r} "
                                f"(files: {', '.join(ref.files[:10])}"
                                f"{' …' if len(ref.files) > 10 else ''})")

    def read_bytes(self, stage: str, file: str) -> bytes:
        ref = self.artifact(stage)
        entry = self._entry(ref, file)
        if ref.path is not None:
            return (ref.path / file).read_bytes()
        return self.remote.read_bytes(stage, entry, f"remote {ref.remote} {stage}/"
                                                    f"{ref.key[:12]} file {file!r}")

    def read_json(self, stage: str, file: str) -> Any:
        try:
            return json.loads(self.read_bytes(stage, file))
        except ValueError as e:
            raise PipelineError(f"{stage}/{file}: not valid JSON ({e})") from None

    def read_jsonl(self, stage: str, file: str) -> list[Any]:
        out = []
        for i, line in enumerate(self.read_bytes(stage, file).decode("utf-8").splitlines(), 1):
            if line.strip():
                try:
                    out.append(json.loads(line))
                except ValueError as e:
                    raise PipelineError(f"{stage}/{file}:{i}: not valid JSON ({e})") from None
        return out

    def open_zarr(self, stage: str, partition: str | None = None, name: str | None = None):
        """One Zarr store of an artifact as a lazy `xarray.Dataset` (dims and coordinates
        attached; data is read, and on a remote digest-checked, only when computed).

        `partition` picks a partition of a partitioned stage (a sequence id, e.g. "38");
        `name` the store (default: the only `*.zarr` directory there)."""
        import xarray as xr

        ref = self.artifact(stage)
        parts = ref.manifest.get("partitions", {})
        if partition is not None:
            partition = str(partition)
            if partition not in parts:
                raise PipelineError(f"artifact {stage}/{ref.key[:12]} has no partition "
                                    f"{partition!r} (it has: {', '.join(parts) or 'none'})")
            files, prefix = parts[partition]["files"], f"parts/{partition}/"
        elif parts:
            raise PipelineError(f"stage {stage!r} is partitioned: pass a partition "
                                f"(one of {', '.join(parts)})")
        else:
            files, prefix = ref.manifest.get("files", {}), ""
        stores = sorted({rel.split("/")[0] for rel in files if rel.split("/")[0].endswith(".zarr")})
        name = name or (stores[0] if len(stores) == 1 else None)
        if name not in stores:
            raise PipelineError(f"{stage}/{prefix or ''}: choose a Zarr store with name= "
                                f"(there: {', '.join(stores) or 'none'})")
        local = None
        if ref.path is not None:
            local = ref.path / prefix / name
        elif partition is not None and self.store.has_partition(stage, parts[partition]["key"]):
            local = self.store.partition_dir(stage, parts[partition]["key"]) / name
        if local is not None:
            return xr.open_zarr(local, consolidated=False, zarr_format=3)
        inner = {rel[len(name) + 1:]: e for rel, e in files.items() if rel.startswith(name + "/")}
        where = f"remote {ref.remote} {stage}/{ref.key[:12]} file '{prefix}{name}/"
        store = VerifiedStore(lambda k: self.remote.read_bytes(stage, inner[k], f"{where}{k}'"),
                              inner)
        return xr.open_zarr(store, consolidated=False, zarr_format=3)


def _verified_store_class():
    from zarr.abc.store import OffsetByteRequest, RangeByteRequest, Store, SuffixByteRequest

    class _VerifiedStore(Store):
        """A read-only Zarr store over an artifact's manifest: keys are the manifest's files,
        values come from `read(key)`, which checks each body's digest (decision 0180)."""

        supports_writes = False
        supports_deletes = False
        supports_partial_writes = False
        supports_listing = True

        def __init__(self, read, files: Mapping[str, Any]) -> None:  # noqa: ANN001
            super().__init__(read_only=True)
            self._read, self._files = read, dict(files)

        def __eq__(self, other: object) -> bool:
            return self is other

        async def get(self, key: str, prototype, byte_range=None):  # noqa: ANN001, ANN201
            if key not in self._files:
                return None
            data = await asyncio.to_thread(self._read, key)
            if isinstance(byte_range, RangeByteRequest):
                data = data[byte_range.start:byte_range.end]
            elif isinstance(byte_range, OffsetByteRequest):
                data = data[byte_range.offset:]
            elif isinstance(byte_range, SuffixByteRequest):
                data = data[-byte_range.suffix:]
            return prototype.buffer.from_bytes(data)

        async def get_partial_values(self, prototype, key_ranges):  # noqa: ANN001, ANN201
            return [await self.get(k, prototype, r) for k, r in key_ranges]

        async def exists(self, key: str) -> bool:
            return key in self._files

        async def set(self, key, value) -> None:  # noqa: ANN001
            raise PermissionError("artifacts are immutable")

        async def delete(self, key) -> None:  # noqa: ANN001
            raise PermissionError("artifacts are immutable")

        async def set_partial_values(self, key_start_values) -> None:  # noqa: ANN001
            raise PermissionError("artifacts are immutable")

        async def list(self) -> AsyncIterator[str]:
            for k in sorted(self._files):
                yield k

        async def list_prefix(self, prefix: str) -> AsyncIterator[str]:
            for k in sorted(self._files):
                if k.startswith(prefix):
                    yield k

        async def list_dir(self, prefix: str) -> AsyncIterator[str]:
            prefix = prefix.rstrip("/") + "/" if prefix else ""
            seen = set()
            for k in sorted(self._files):
                if k.startswith(prefix):
                    child = k[len(prefix):].split("/")[0]
                    if child not in seen:
                        seen.add(child)
                        yield child

    return _VerifiedStore


def VerifiedStore(read, files: Mapping[str, Any]):  # noqa: ANN001, ANN201, N802
    """A read-only, digest-checking Zarr store (zarr imported only when one is made)."""
    return _verified_store_class()(read, files)


# -- module-level shortcuts ----------------------------------------------------------------
def _pipeline(kw: dict[str, Any]) -> Pipeline:
    return Pipeline(kw.pop("config", None), kw.pop("overrides", ()), kw.pop("store", None),
                    kw.pop("remote", None))


def artifact(stage: str, **kw: Any) -> ArtifactRef:
    """`Pipeline(config, overrides, store, remote).artifact(stage)`."""
    compute = kw.pop("compute", False)
    return _pipeline(kw).artifact(stage, compute=compute)


def open_zarr(stage: str, partition: str | None = None, **kw: Any):  # noqa: ANN201
    name = kw.pop("name", None)
    return _pipeline(kw).open_zarr(stage, partition, name=name)


def read_json(stage: str, file: str, **kw: Any) -> Any:
    return _pipeline(kw).read_json(stage, file)


def read_jsonl(stage: str, file: str, **kw: Any) -> list[Any]:
    return _pipeline(kw).read_jsonl(stage, file)


__all__ = ["Pipeline", "ArtifactRef", "ArtifactMissing", "artifact", "open_zarr", "read_json",
           "read_jsonl"]
