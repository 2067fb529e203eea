"""Sharing through a remote, behind the CLI's push / pull / gc --remote and `run`'s restores:
which stages and partitions to move, and which stages a run needs at all once some of them can
be restored (restoring a stage makes its inputs unnecessary)."""
from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from artifacts.remote import Remote
from artifacts.store import Store

from .errors import PipelineError


def split_names(values: Iterable[str] | None) -> list[str] | None:
    """`--only a,b --only c` / `--only "a b"` -> ['a', 'b', 'c'] (None when not given)."""
    if not values:
        return None
    out = [v for value in values for v in re.split(r"[,\s]+", value) if v]
    return list(dict.fromkeys(out)) or None


def check_stages(names: list[str] | None, known: Iterable[str], what: str) -> list[str] | None:
    known = list(known)
    for name in names or ():
        if name not in known:
            import difflib

            close = difflib.get_close_matches(name, known, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"stages: {', '.join(known) or 'none'}"
            raise PipelineError(f"--only: no stage {name!r} {what} ({hint})")
    return names


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def push(store: Store, remote: Remote, only: list[str] | None, partitions: list[str] | None,
         echo: Callable[[str], None]) -> dict[str, Any]:
    """Push the current artifact of every stage with a ref (or of `only`); with `partitions`,
    only those partitions of partitioned stages (no artifact manifest, no ref)."""
    refs = store.refs()
    if not refs:
        raise PipelineError(f"nothing to push: the store {store.root} has no committed stages")
    check_stages(only, refs, "in the local store's refs")
    started = time.perf_counter()
    report = []
    for stage, ref in refs.items():
        if only is not None and stage not in only:
            continue
        key = ref["key"]
        if not store.has(stage, key):
            echo(f"  {stage:<14} {key[:12]} skipped (not in the local store)")
            report.append({"stage": stage, "key": key, "state": "absent locally"})
            continue
        n = remote.push(store, stage, key, partitions=partitions)
        partial = partitions is not None and bool(store.manifest(stage, key).get("partitions"))
        if not partial:
            remote.write_ref(stage, key)
        state = "present" if n["skipped"] else ("partitions pushed" if partial else "pushed")
        echo(f"  {stage:<14} {key[:12]} {state}"
             + ("" if n["skipped"] else f" ({n['files']} files, {_mb(n['bytes'])})"))
        report.append({"stage": stage, "key": key, "state": state, "files": n["files"],
                       "bytes": n["bytes"]})
    return {"stages": report, "files": remote.stats.files, "bytes": remote.stats.bytes,
            "seconds": round(time.perf_counter() - started, 3)}


def pull(store: Store, remote: Remote, keys: Mapping[str, str], only: list[str] | None,
         partitions: list[str] | None, echo: Callable[[str], None]) -> dict[str, Any]:
    """Pull each stage's artifact for the config (or only `only`); with `partitions`, only
    those partitions of partitioned stages (into the local partition store)."""
    check_stages(only, keys, "in this config")
    started = time.perf_counter()
    report = []
    for stage, key in keys.items():
        if only is not None and stage not in only:
            continue
        if store.has(stage, key):
            state = "present"
        elif remote.has(stage, key):
            counts = remote.pull(store, stage, key, partitions=partitions)
            state = "pulled" if store.has(stage, key) else (
                f"partitions pulled ({counts['restored']} fetched, {counts['cached']} local)")
        else:
            state = "not on remote"
        echo(f"  {stage:<14} {key[:12]} {state}")
        report.append({"stage": stage, "key": key, "state": state})
    return {"stages": report, "files": remote.stats.files, "bytes": remote.stats.bytes,
            "seconds": round(time.perf_counter() - started, 3)}


def needed_with_remote(needed: list[str], inputs: Mapping[str, Iterable[str]],
                       targets: Iterable[str], keys: Mapping[str, str], store: Store,
                       remote: Remote | None, force: Iterable[str] = ()) -> list[str]:
    """The stages of `needed` a run must touch to make `targets` available: a stage that will
    be restored from the remote needs none of its inputs (so `run --until S` with S on the
    remote fetches S alone). Locally cached stages keep their inputs listed, as without a
    remote. Order is kept (topological)."""
    if remote is None:
        return needed
    force = set(force)
    required = set(targets) & set(needed)
    for name in reversed(needed):
        if name not in required:
            continue
        restorable = (name not in force and not store.has(name, keys[name])
                      and remote.has(name, keys[name]))
        if not restorable:
            required.update(inputs[name])
    return [n for n in needed if n in required]

