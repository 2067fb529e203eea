"""Generate `dvc.yaml` (and its `params.yaml`) from the stage registry, so `dvc repro` runs the
same stages: one DVC stage per pipeline stage, `params:` on the config sections it reads,
`deps:` on its code (the transitive project module set the recipe key hashes).

Each DVC stage's output is the stage's ref file (`.pipeline/refs/<stage>.json`, not cached by
DVC, persisted): it changes exactly when the stage's recipe key changes, and downstream stages
depend on it, which gives DVC the same graph."""
from __future__ import annotations

import os
from pathlib import Path

from artifacts.codehash import CodeError, CodeHasher

from .config import DEFAULT_PROFILE, load_config
from .plan import enabled_stages
from .registry import StageTable

PARAMS_FILE = "params.yaml"
HEADER = "# Generated from pipeline/registry.py by `pipeline dag --dvc --write`; do not edit.\n"


def _rel(path: Path, root: Path) -> str:
    try:
        return path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return os.path.relpath(path, root)


def dvc_stages(table: StageTable, root: Path | None = None) -> dict[str, dict]:
    root = root or Path.cwd()
    cfg = load_config(None, (), model=table.config_model, default=table.profile).config
    hasher = CodeHasher()
    stages: dict[str, dict] = {}
    for name, inputs in enabled_stages(cfg, table).items():
        spec = table.spec(name)
        try:
            files = sorted(_rel(p, root) for p in hasher.module_files(
                spec.module, spec.unread_code(cfg)).values())
        except CodeError:  # not written yet: depend on the file it will be
            files = [spec.module.replace(".", "/") + ".py"]
        deps = files + [f".pipeline/refs/{i}.json" for i in inputs]
        stages[name] = {
            "cmd": f"pipeline run --only {name} -c {PARAMS_FILE}",
            "params": [{PARAMS_FILE: list(spec.read_sections(cfg))}],
            "deps": deps,
            "outs": [{f".pipeline/refs/{name}.json": {"cache": False, "persist": True}}],
        }
    return stages


def dvc_yaml(table: StageTable, root: Path | None = None) -> str:
    import yaml

    return HEADER + yaml.safe_dump({"stages": dvc_stages(table, root)}, sort_keys=False,
                                   default_flow_style=False)


def params_yaml(table: StageTable) -> str:
    """The params file DVC reads: the table's default profile, verbatim."""
    return Path(table.profile or DEFAULT_PROFILE).read_text(encoding="utf-8")
