"""The DAG and every stage's recipe key under a config, computed without running (or importing)
any stage: keys chain statically, because each input key is itself a recipe key."""
from __future__ import annotations

import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from artifacts.codehash import CodeError, CodeHasher, combined_hash
from artifacts.digest import file_digest, recipe_key
from schemas.base import SCHEMA_VERSION

from .errors import ConfigError, PipelineError
from .registry import StageSpec, StageTable


@dataclass(frozen=True)
class StagePlan:
    spec: StageSpec
    key: str
    recipe: dict[str, Any]            # what the key hashes (kept in refs to explain staleness)
    code_modules: dict[str, str]      # module -> normalised hash (names the module that changed)
    inputs: tuple[str, ...]
    # Per-sequence stage: sequence -> the recipe of its part (docs/store.md §1.3) and its key.
    seq_recipes: dict[int, dict[str, Any]] = field(default_factory=dict)
    sequences: dict[int, str] = field(default_factory=dict)
    # Per-sequence input -> the sequences of it this stage reads (its key covers only those).
    reads: dict[str, tuple[int, ...]] = field(default_factory=dict)
    # A stage with source data: sequences -> {file: identity}, the maps behind the digests its
    # sequence recipes hold under "data" (computed on demand: run and status --explain).
    data_files: Callable[[Sequence[int]], Mapping[int, Any]] | None = None

    @property
    def name(self) -> str:
        return self.spec.name


def _is_content_file(annotation: Any, info: Any = None) -> bool:
    extra = getattr(info, "json_schema_extra", None)
    if isinstance(extra, dict) and extra.get("recipe") == "content":
        return True
    for meta in getattr(annotation, "__metadata__", ()):
        extra = getattr(meta, "json_schema_extra", None)
        if isinstance(extra, dict) and extra.get("recipe") == "content":
            return True
    return any(_is_content_file(arg) for arg in typing.get_args(annotation))


def _marker(info: Any) -> str | None:
    extra = getattr(info, "json_schema_extra", None)
    return extra.get("recipe") if isinstance(extra, dict) else None


def recipe_section(section: Any, where: str, per_sequence: bool = False) -> Any:
    """A section's JSON value for the recipe: `ContentFile` values become their file's digest,
    so moving a file changes nothing and editing it changes the key. Fields marked
    `location` (where data lives, e.g. `ingest.roots`) are in no key; fields marked `sequences`
    (which sequences, e.g. `ingest.split`) are not in a per-sequence key, nor are fields
    marked `per_sequence` (sequence -> entry, e.g. `simulate.scenes`): `sequence_entries`
    gives a sequence its own entry."""
    from pydantic import BaseModel

    data = section.model_dump(mode="json")
    for name, info in type(section).model_fields.items():
        value = getattr(section, name)
        mark = _marker(info)
        if mark == "location" or (per_sequence and mark in ("sequences", "per_sequence")):
            data.pop(name, None)
        elif isinstance(value, BaseModel):
            data[name] = recipe_section(value, f"{where}.{name}")
        elif value is not None and _is_content_file(info.annotation, info):
            try:
                data[name] = file_digest(Path(value))
            except OSError as e:
                raise ConfigError(f"config key '{where}.{name}': cannot read {value}: "
                                  f"{e.strerror or e}") from None
    return data


def sequence_entries(section: Any, seq: int) -> dict[str, Any]:
    """The fields marked `per_sequence` (a mapping sequence -> entry) that have an entry for
    `seq`, each as {seq: entry}: all that a sequence's key holds of them, so adding an entry
    for one sequence changes no other sequence's key."""
    out: dict[str, Any] = {}
    for name, info in type(section).model_fields.items():
        if _marker(info) == "per_sequence":
            entry = (getattr(section, name) or {}).get(seq)
            if entry is not None:
                dumped = entry.model_dump(mode="json") if hasattr(entry, "model_dump") else entry
                out[name] = {str(seq): dumped}
    return out


def enabled_stages(cfg: Any, table: StageTable) -> dict[str, tuple[str, ...]]:
    """Enabled stage -> its inputs, in table (topological) order."""
    out: dict[str, tuple[str, ...]] = {}
    for spec in table.stages:
        if not spec.enabled(cfg):
            continue
        inputs = tuple(spec.inputs(cfg))
        for name in inputs:
            if name not in out:
                why = "is disabled by the config" if name in table.names else "does not exist"
                raise PipelineError(f"stage {spec.name!r} needs input {name!r}, which {why}")
        out[spec.name] = inputs
    return out


def plan(cfg: Any, table: StageTable, hasher: CodeHasher,
         data_cache: Path | None = None) -> dict[str, StagePlan]:
    """Every enabled stage's key, recipe and code modules (docs/store.md §1, §1.3).

    A per-sequence stage gets a key per sequence: its code, its config without the sequence
    lists, the sequence and its split, its inputs' keys for that sequence (or whole keys of
    non-sequence inputs) and the content identity of the sequence's source data. Any other
    stage's recipe holds, for a per-sequence input, the keys of exactly the sequences it
    reads (`StageSpec.reads`), so an edit of a split it does not read leaves its key alone.
    Source data enters a sequence recipe as one digest (`StageSpec.data`), not as its file map.
    `data_cache` (default: `data.json` beside the code cache) caches file identities."""
    if data_cache is None and hasher.cache_file is not None:
        data_cache = Path(hasher.cache_file).with_name("data.json")
    plans: dict[str, StagePlan] = {}
    for name, inputs in enabled_stages(cfg, table).items():
        spec = table.spec(name)
        try:
            modules = hasher.module_hashes(spec.module, spec.unread_code(cfg))
        except CodeError as e:
            raise PipelineError(f"stage {name!r}: {e}") from None
        code = combined_hash(modules)
        sections = spec.read_sections(cfg)     # those its route reads (decision 0247)
        whole = {i: plans[i].key for i in inputs if not plans[i].spec.per_sequence}
        by_seq = [i for i in inputs if plans[i].spec.per_sequence]
        recipe: dict[str, Any] = {
            "stage": name,
            "code": code,
            "config": {s: recipe_section(getattr(cfg, s), s) for s in sections},
            "inputs": whole,
            "schema_version": SCHEMA_VERSION,
        }
        seq_recipes: dict[int, dict[str, Any]] = {}
        seq_keys: dict[int, str] = {}
        reads: dict[str, tuple[int, ...]] = {}
        if spec.per_sequence:
            seq_config = {s: recipe_section(getattr(cfg, s), s, per_sequence=True)
                          for s in sections}
            data = spec.data(cfg, data_cache) if spec.data is not None else None
            for seq, split in _sequences(cfg, table, spec).items():
                own = {s: sequence_entries(getattr(cfg, s), seq) for s in sections}
                config = {s: {**c, **own[s]} if own[s] else c for s, c in seq_config.items()}
                r = {"stage": name, "code": code, "config": config, "sequence": seq,
                     "inputs": {**whole, **{i: plans[i].sequences.get(seq) for i in by_seq}},
                     "schema_version": SCHEMA_VERSION}
                if spec.sequences is None:  # its sequences are the split config's: it sees the split
                    r["split"] = split
                if data is not None:
                    r["data"] = data.get(seq)
                seq_recipes[seq] = r
            for i in by_seq:
                reads[i] = tuple(s for s in seq_recipes if s in plans[i].sequences)
            seq_keys = {s: recipe_key(r) for s, r in seq_recipes.items()}
            recipe["sequences"] = {str(s): k for s, k in seq_keys.items()}
        else:
            splits = set(spec.reads(cfg))
            recipe["reads"] = {}
            for i in by_seq:
                src = plans[i]
                wanted = splits | set(src.spec.shared_splits)
                reads[i] = tuple(s for s, r in src.seq_recipes.items() if r.get("split") in wanted)
                recipe["reads"][i] = {"splits": sorted(splits),
                                      "sequences": {str(s): src.sequences[s] for s in reads[i]}}
        files = None if spec.data_files is None else partial(spec.data_files, cfg, data_cache)
        plans[name] = StagePlan(spec, recipe_key(recipe), recipe, modules, inputs, seq_recipes,
                                seq_keys, reads, files)
    hasher.save()
    return plans


def _sequences(cfg: Any, table: StageTable, spec: StageSpec) -> dict[int, str | None]:
    """A per-sequence stage's sequences -> split, in order."""
    if spec.sequences is not None:
        return dict(sorted(spec.sequences(cfg).items()))
    lists = table.split_lists(cfg)
    return dict(sorted((s, split) for split in spec.reads(cfg) for s in lists.get(split, ())))


def descendants(graph: dict[str, tuple[str, ...]], start: str) -> list[str]:
    out = {start}
    for name, inputs in graph.items():  # topological order: one pass suffices
        if out.intersection(inputs):
            out.add(name)
    return [n for n in graph if n in out]


def ancestors(graph: dict[str, tuple[str, ...]], target: str) -> list[str]:
    out, todo = set(), [target]
    while todo:
        n = todo.pop()
        if n not in out:
            out.add(n)
            todo.extend(graph[n])
    return [n for n in graph if n in out]


def select(graph: dict[str, tuple[str, ...]], *, until: str | None = None,
           only: str | None = None, from_: str | None = None) -> tuple[list[str], list[str]]:
    """(stages to run, stages whose artifacts are needed): `needed` is a superset of `run`,
    in topological order; needed-but-not-run stages must already exist (or be restorable)."""
    chosen = [s for s in (until, only, from_) if s is not None]
    if len(chosen) > 1:
        raise PipelineError("use at most one of --until, --only, --from")
    for s in chosen:
        if s not in graph:
            import difflib

            close = difflib.get_close_matches(s, list(graph), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (stages: {', '.join(graph)})"
            raise PipelineError(f"unknown or disabled stage {s!r}{hint}")
    if until:
        run = ancestors(graph, until)
    elif only:
        run = [only]
    elif from_:
        run = descendants(graph, from_)
    else:
        run = list(graph)
    needed: set[str] = set()
    for s in run:
        needed.update(ancestors(graph, s))
    return run, [n for n in graph if n in needed]
