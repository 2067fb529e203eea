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


def causes(ref: dict[str, Any], p: StagePlan) -> list[dict[str, str]]:
    """Why the ref's recipe differs from the plan's, most specific first."""
    old, new = ref.get("recipe", {}), p.recipe
    out: list[dict[str, str]] = []
    old_mods, new_mods = ref.get("code_modules", {}), p.code_modules
    for m in sorted(set(old_mods) | set(new_mods)):
        if m not in old_mods:
            out.append({"kind": "code", "detail": f"{m}: module added"})
        elif m not in new_mods:
            out.append({"kind": "code", "detail": f"{m}: module removed"})
        elif old_mods[m] != new_mods[m]:
            out.append({"kind": "code", "detail": f"{m}: code changed"})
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
            fa = oi[k][:12] if k in oi else "(none)"
            fb = ni[k][:12] if k in ni else "(none)"
            out.append({"kind": "input", "detail": f"{k}: {fa} -> {fb}"})
    return out


def stage_status(store: Store, p: StagePlan) -> dict[str, Any]:
    if store.has(p.name, p.key):
        return {"name": p.name, "state": "fresh", "key": p.key, "causes": []}
    ref = store.read_ref(p.name)
    found = causes(ref, p) if ref and ref.get("key") != p.key else []
    if not found:
        detail = ("never computed" if ref is None
                  else f"artifact {p.key[:12]} is no longer in the store")
        return {"name": p.name, "state": "missing", "key": p.key,
                "causes": [{"kind": "missing", "detail": detail}]}
    return {"name": p.name, "state": "stale", "key": p.key, "causes": found}


def status(store: Store, plans: dict[str, StagePlan]) -> dict[str, Any]:
    return {"stages": [stage_status(store, p) for p in plans.values()]}
