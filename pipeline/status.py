"""`status`: is each stage's artifact for the current config fresh, stale or missing, and why.

Causes compare the current recipe with the one recorded in the stage's ref (the last artifact
committed or used): config keys with old -> new values, code modules that changed, inputs whose
keys changed."""
from __future__ import annotations

import json
from typing import Any

from artifacts.store import Store

from .plan import StagePlan


def _flatten(obj: Any, prefix: str, out: dict[str, Any]) -> dict[str, Any]:
    if isinstance(obj, dict) and obj:
        for k, v in obj.items():
            _flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    else:
        out[prefix] = obj
    return out


def _show(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def causes(ref: dict[str, Any], p: StagePlan, store: Store | None = None) -> list[dict[str, str]]:
    """Why the ref's recipe differs from the plan's, most specific first."""
    old, new = ref.get("recipe", {}), p.recipe
    out: list[dict[str, str]] = []
    for m, how in _changes(ref.get("code_modules", {}), p.code_modules):
        what = "code changed" if how == "changed" else f"module {how}"
        out.append({"kind": "code", "detail": f"{m}: {what}"})
    if old.get("schema_version") != new["schema_version"]:
        out.append({"kind": "code", "detail": f"schema_version: {old.get('schema_version')} -> "
                                              f"{new['schema_version']}"})
    oc, nc = _flatten(old.get("config", {}), "", {}), _flatten(new["config"], "", {})
    missing = object()
    for k in sorted(set(oc) | set(nc)):
        a, b = oc.get(k, missing), nc.get(k, missing)
        if a != b:
            fa = "(unset)" if a is missing else _show(a)
            fb = "(unset)" if b is missing else _show(b)
            out.append({"kind": "config", "detail": f"{k}: {fa} -> {fb}"})
    oi, ni = old.get("inputs", {}), new["inputs"]
    for k in sorted(set(oi) | set(ni)):
        if oi.get(k) != ni.get(k):
            fa = oi[k][:12] if isinstance(oi.get(k), str) else "(none)"
            fb = ni[k][:12] if isinstance(ni.get(k), str) else "(none)"
            out.append({"kind": "input", "detail": f"{k}: {fa} -> {fb}"})
    # What it reads of per-sequence inputs: the sequences that came, went or changed.
    orr, nr = old.get("reads", {}), new.get("reads", {})
    for k in sorted(set(orr) | set(nr)):
        a, b = orr.get(k, {}).get("sequences", {}), nr.get(k, {}).get("sequences", {})
        for detail in _sequence_changes(a, b):
            out.append({"kind": "input", "detail": f"{k} {detail}"})
    if "sequences" in new:
        a, b = old.get("sequences", {}), new["sequences"]
        changed = [s for s in b if s in a and a[s] != b[s]]
        for detail in _sequence_changes(a, b, skip_changed=True):
            out.append({"kind": "input", "detail": detail})
        for s in sorted(changed, key=_seq_order):
            out += _sequence_causes(store, ref, p, int(s)) if store is not None else [
                {"kind": "input", "detail": f"sequence {s}: changed"}]
    return out


def _changes(old: dict, new: dict) -> list[tuple[str, str]]:
    """(key, added | removed | changed) for the keys whose values differ, sorted."""
    return [(k, "added" if k not in old else "removed" if k not in new else "changed")
            for k in sorted(set(old) | set(new)) if old.get(k, _NONE) != new.get(k, _NONE)]


_NONE = object()


def _seq_order(s: str) -> tuple:
    return (not s.isdigit(), int(s) if s.isdigit() else 0, s)


def _sequence_changes(a: dict, b: dict, skip_changed: bool = False) -> list[str]:
    out = []
    for s in sorted(set(a) | set(b), key=_seq_order):
        if s not in a:
            out.append(f"sequence {s}: added")
        elif s not in b:
            out.append(f"sequence {s}: removed")
        elif a[s] != b[s] and not skip_changed:
            out.append(f"sequence {s}: changed")
    return out


def _sequence_causes(store: Store, ref: dict[str, Any], p: StagePlan,
                     seq: int) -> list[dict[str, str]]:
    """Why one sequence's key changed: its old part recipe (in the ref's artifact) against the
    new one, down to the source file whose content changed."""
    old, old_files = None, None
    try:
        entry = store.manifest(p.name, ref["key"]).get("partitions", {}).get(str(seq))
        if entry:
            part = store.partition_manifest(p.name, entry["key"])
            old, old_files = part.get("recipe"), part.get("data")
    except Exception:  # noqa: BLE001 - gone or unreadable: say less, never fail status
        old = None
    new = p.seq_recipes.get(seq, {})
    if not isinstance(old, dict):
        return [{"kind": "input", "detail": f"sequence {seq}: changed"}]
    out = []
    if old.get("split") != new.get("split"):
        out.append({"kind": "config", "detail": f"sequence {seq}: split {old.get('split')} -> "
                                                f"{new.get('split')}"})
    oc, nc = _flatten(old.get("config", {}), "", {}), _flatten(new.get("config", {}), "", {})
    for k in sorted(set(oc) | set(nc)):
        if oc.get(k) != nc.get(k):
            out.append({"kind": "config", "detail": f"{k}: {_show(oc.get(k))} -> {_show(nc.get(k))}"})
    oi, ni = old.get("inputs", {}), new.get("inputs", {})
    for k in sorted(set(oi) | set(ni)):
        if oi.get(k) != ni.get(k):
            out.append({"kind": "input", "detail": f"{k} sequence {seq}: changed"})
    if old.get("data") != new.get("data"):  # the digest of its files: name the files
        a = old_files if isinstance(old_files, dict) else \
            old["data"] if isinstance(old.get("data"), dict) else {}  # a map: an older store
        b = (p.data_files([seq]).get(seq) if p.data_files is not None else None) or {}
        for f, how in _changes(a, b):
            what = "content changed" if how == "changed" else f"file {how}"
            out.append({"kind": "input", "detail": f"sequence {seq}: {seq}/{f}: {what}"})
    return out or [{"kind": "input", "detail": f"sequence {seq}: changed"}]


def stage_status(store: Store, p: StagePlan) -> dict[str, Any]:
    if store.has(p.name, p.key):
        return {"name": p.name, "state": "fresh", "key": p.key, "causes": []}
    ref = store.read_ref(p.name)
    found = causes(ref, p, store) if ref and ref.get("key") != p.key else []
    if not found:
        detail = ("never computed" if ref is None
                  else f"artifact {p.key[:12]} is no longer in the store")
        return {"name": p.name, "state": "missing", "key": p.key,
                "causes": [{"kind": "missing", "detail": detail}]}
    return {"name": p.name, "state": "stale", "key": p.key, "causes": found}


def status(store: Store, plans: dict[str, StagePlan]) -> dict[str, Any]:
    return {"stages": [stage_status(store, p) for p in plans.values()]}
