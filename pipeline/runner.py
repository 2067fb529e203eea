"""The runner: for each selected stage, reuse (cached), restore from a remote (restored) or run
and commit (ran). One line per stage goes to stderr; stage errors become `stage 'X' failed`."""
from __future__ import annotations

import importlib
import sys
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from artifacts.manifest import StoreError, check_name
from artifacts.remote import Remote
from artifacts.store import Store
from artifacts.view import Artifact
from artifacts.digest import canonical_json, recipe_key
from artifacts.fsutil import os_error_hint

from .errors import PipelineError
from .plan import StagePlan
from .registry import StageTable


class StageFailed(PipelineError):
    """A stage raised or returned invalid outputs; earlier artifacts are intact."""


@dataclass
class StageResult:
    name: str
    action: str                     # ran | cached | restored
    key: str
    seconds: float
    partitions: dict[str, int] | None = None

    def as_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "action": self.action, "key": self.key,
                               "seconds": round(self.seconds, 3)}
        if self.partitions is not None:
            out["partitions"] = self.partitions
        return out


GPU_DRIVER = Path("/proc/driver/nvidia/version")   # present: the stages will run on the GPU


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@dataclass
class Runner:
    store: Store
    cfg: Any
    table: StageTable
    plans: dict[str, StagePlan]
    remote: Remote | None = None
    force: bool = False
    debug: bool = False
    echo: Callable[[str], None] = _stderr
    results: list[StageResult] = field(default_factory=list)
    _told_precision: bool = field(default=False, init=False, repr=False)

    def run(self, to_run: list[str], needed: list[str]) -> list[StageResult]:
        """Make every `needed` artifact available, running those in `to_run` if required."""
        for name in needed:
            started = time.perf_counter()
            result = self._stage(self.plans[name], runnable=name in to_run)
            result.seconds = time.perf_counter() - started
            self.results.append(result)
            self.echo(f"  {name:<14} {result.action:<8} {result.key[:12]}  "
                      f"{result.seconds:6.2f}s{_parts_text(result.partitions)}")
        return self.results

    # -- one stage --------------------------------------------------------------------------
    def _stage(self, p: StagePlan, runnable: bool) -> StageResult:
        force = self.force and runnable
        if not force and self.store.has(p.name, p.key):
            return self._done(p, "cached", self._cached_parts(p))
        if not force and self.remote is not None and self.remote.has(p.name, p.key):
            counts = self.remote.pull(self.store, p.name, p.key)
            return self._done(p, "restored", self._parts(p, 0, **counts))
        if not runnable:
            raise PipelineError(
                f"stage {p.name!r} is needed as an input but has no artifact for this config "
                f"(key {p.key[:12]}); run `pipeline run --until {p.name}` first")
        with self._locked(p.name, p.key):
            if not force and self.store.has(p.name, p.key):  # computed while we waited
                return self._done(p, "cached", self._cached_parts(p))
            self.store.clean_staging(p.name, p.key)
            parts = self._execute(p, force)
        return self._done(p, "ran", parts)

    def _done(self, p: StagePlan, action: str, parts: dict[str, int] | None) -> StageResult:
        n = None if parts is None else sum(parts.values())
        self.store.write_ref(p.name, p.key, p.recipe, p.code_modules, n_partitions=n)
        return StageResult(p.name, action, p.key, 0.0, parts)

    def _parts(self, p: StagePlan, ran: int = 0, cached: int = 0,
               restored: int = 0) -> dict[str, int] | None:
        if not p.spec.partitioned:
            return None
        return {"ran": ran, "cached": cached, "restored": restored}

    def _tell_precision(self, section: Any) -> None:
        """Once a run, before the first stage with `precision: auto` computes: why it will run
        fp32 on a CPU without bf16 units, so that twice the README's times do not look like a
        fault. Here, not in the stages, so that no stage's code (and key) changes with it."""
        if self._told_precision or getattr(section, "precision", None) != "auto":
            return
        from stages.training.precision import cpu_has_bf16

        self._told_precision = True
        if cpu_has_bf16() or GPU_DRIVER.exists():
            return
        self.echo("  precision auto: this CPU has no bf16 units (no amx_bf16 or avx512_bf16 in "
                  "/proc/cpuinfo), so training and decoding run in fp32: expect about twice the "
                  "README's bf16 times (the demo: about 21 min on 2 AVX2 cores)")

    def _cached_parts(self, p: StagePlan) -> dict[str, int] | None:
        if not p.spec.partitioned:
            return None
        # The ref remembers the count, so a no-op run does not read a (large) manifest.
        ref = self.store.read_ref(p.name)
        if ref and ref.get("key") == p.key and isinstance(ref.get("n_partitions"), int):
            return self._parts(p, cached=ref["n_partitions"])
        return self._parts(p, cached=len(self.store.manifest(p.name, p.key).get("partitions", {})))

    def _locked(self, stage: str, key: str):  # noqa: ANN202
        lock = self.store.lock(stage, key)

        def waiting(owner: dict[str, Any]) -> None:
            self.echo(f"  {stage:<14} waiting  (another run holds it: pid {owner.get('pid')} "
                      f"on {owner.get('host')})")

        lock.acquire(on_wait=waiting)
        return _Release(lock)

    def _execute(self, p: StagePlan, force: bool) -> dict[str, int] | None:
        module = self._import(p)
        section = getattr(self.cfg, p.spec.section)
        self._tell_precision(section)
        read = p.spec.read_sections(self.cfg)      # a section its key leaves out: None
        extras = {s: getattr(self.cfg, s) if s in read else None for s in p.spec.extra_sections}
        inputs = self._inputs(p)
        try:
            for art in inputs.values():
                self.store.check_files(art)  # a stat per file: damage stops the run, named
        except StoreError as e:
            raise StageFailed(f"stage {p.name!r} cannot run: {e}") from None
        started = time.perf_counter()
        parts_done: dict[str, str] | None = None
        counts = None
        if p.spec.partitioned:
            parts_done, counts = self._run_partitions(p, module, section, inputs, extras, force)
        staging = self.store.staging(p.name, p.key)
        try:
            if parts_done is None:
                scratch = self.store.scratch_dir(p.name, p.key, fresh=force)
                raw = self._call(p, "run", module.run, section, inputs, staging.out, scratch,
                                 **extras)
            else:
                self.store.link_partitions(staging, parts_done)
                committed = {n: (self.store.partition_dir(p.name, k),
                                 self.store.partition_manifest(p.name, k)["summary"])
                             for n, k in parts_done.items()}
                raw = self._call(p, "finalize", module.finalize, section, inputs, committed,
                                 staging.out, **extras)
            outputs = self._validate_outputs(p, raw)
            self.store.commit(staging, recipe=p.recipe, code_modules=p.code_modules,
                              outputs=outputs, seconds=time.perf_counter() - started,
                              partitions=parts_done, replace=force)
        except StoreError as e:
            raise StageFailed(f"stage {p.name!r} failed: {e}") from None
        finally:
            self.store.discard(staging)
        return counts

    def _inputs(self, p: StagePlan) -> dict[str, Artifact]:
        """The stage's view of its inputs: a per-sequence input shows only the sequences the
        stage reads (those its key covers), and root-relative data paths get the roots this
        run's config and store resolve them against (docs/store.md §1.3, §1.4)."""
        out: dict[str, Artifact] = {}
        for i in p.inputs:
            art = self.store.load(i, self.plans[i].key)
            spec = self.plans[i].spec
            if i in p.reads:
                wanted = {str(s) for s in p.reads[i]}
                parts = {n: e for n, e in art.manifest.get("partitions", {}).items() if n in wanted}
                art = replace(art, manifest={**art.manifest, "partitions": parts})
            if spec.roots is not None:
                own = {j: self.store.load(j, self.plans[j].key) for j in self.plans[i].inputs}
                art = replace(art, roots=tuple(spec.roots(self.cfg, own)))
            out[i] = art
        return out

    def _partition_recipe(self, p: StagePlan, name: str, fp: Any) -> dict[str, Any]:
        if not p.spec.per_sequence:
            return {"stage": p.name, "code": p.recipe["code"], "config": p.recipe["config"],
                    "partition": name, "fingerprint": str(fp),
                    "schema_version": p.recipe["schema_version"]}
        seq = int(name) if name.isdigit() else None
        if seq not in p.seq_recipes:
            raise StageFailed(f"stage {p.name!r} failed: partition {name!r} is not one of its "
                              f"sequences under this config ({sorted(p.seq_recipes)})")
        return {**p.seq_recipes[seq], "partition": name, "fingerprint": str(fp)}

    def _run_partitions(self, p: StagePlan, module: Any, section: Any,
                        inputs: Mapping[str, Artifact], extras: dict[str, Any],
                        force: bool) -> tuple[dict[str, str], dict[str, int]]:
        fingerprints = self._call(p, "partitions", module.partitions, section, inputs, **extras)
        if not isinstance(fingerprints, Mapping):
            raise StageFailed(f"stage {p.name!r} failed: partitions() must return a mapping "
                              f"name -> fingerprint, got {type(fingerprints).__name__}")
        counts = {"ran": 0, "cached": 0, "restored": 0}
        done: dict[str, str] = {}
        todo: list[tuple[str, str, dict[str, Any]]] = []
        for name, fp in fingerprints.items():
            try:
                check_name(name, "partition name", f"stage {p.name!r}")
            except StoreError as e:
                raise StageFailed(f"stage {p.name!r} failed: {e}") from None
            precipe = self._partition_recipe(p, name, fp)
            pkey = recipe_key(precipe)
            done[name] = pkey
            if not force and self.store.has_partition(p.name, pkey):
                counts["cached"] += 1
            elif not force and self.remote is not None and self.remote.has_partition(p.name, pkey):
                self.remote.pull_partition(self.store, p.name, pkey)
                counts["restored"] += 1
            else:
                todo.append((name, pkey, precipe))
        data = self._data_files(p, [name for name, _, _ in todo])
        if todo and hasattr(module, "run_partitions"):
            counts["ran"] += self._run_batch(p, module, section, inputs, extras, force, todo,
                                             data)
            counts["cached"] += len(todo) - counts["ran"]
            return done, counts
        for name, pkey, precipe in todo:
            with self._locked(p.name, pkey):
                if not force and self.store.has_partition(p.name, pkey):
                    counts["cached"] += 1
                    continue
                self.store.clean_staging(p.name, pkey)
                staging = self.store.staging(p.name, pkey)
                try:
                    scratch = self.store.scratch_dir(p.name, pkey, fresh=force)
                    summary = self._call(p, f"partition {name!r}", module.run_partition, section,
                                         inputs, name, staging.out, scratch, **extras)
                    summary = self._json_object(p, f"partition {name!r} summary", summary)
                    self.store.commit_partition(staging, name, precipe, summary, replace=force,
                                                data=data.get(name))
                except StoreError as e:
                    raise StageFailed(f"stage {p.name!r} failed: partition {name!r}: {e}") from None
                finally:
                    self.store.discard(staging)
            counts["ran"] += 1
        return done, counts

    def _data_files(self, p: StagePlan, names: list[str]) -> dict[str, Any]:
        """Partition -> the {file: identity} map behind its recipe's data digest (docs/store.md
        §1.4), for the partitions about to run; {} for a stage without source data."""
        seqs = [int(n) for n in names if n.isdigit()]
        if p.data_files is None or not seqs:
            return {}
        return {str(s): m for s, m in p.data_files(seqs).items() if m is not None}

    def _run_batch(self, p: StagePlan, module: Any, section: Any,
                   inputs: Mapping[str, Artifact], extras: dict[str, Any], force: bool,
                   todo: list[tuple[str, str, dict[str, Any]]],
                   data: Mapping[str, Any]) -> int:
        """Partitions a stage computes together (`run_partitions(cfg, inputs, jobs, done)`,
        e.g. in a process pool): each is locked, staged and committed on its own as `done`
        reports it, so a killed batch keeps what finished. Returns how many ran."""
        locks, stagings, jobs = [], {}, {}
        try:
            for name, pkey, precipe in sorted(todo, key=lambda t: t[1]):  # one lock order
                locks.append(self._locked(p.name, pkey))
                if not force and self.store.has_partition(p.name, pkey):
                    continue
                self.store.clean_staging(p.name, pkey)
                stagings[name] = (self.store.staging(p.name, pkey), precipe)
                jobs[name] = (stagings[name][0].out, self.store.scratch_dir(p.name, pkey))

            def done(name: str, summary: Any) -> None:
                staging, precipe = stagings[name]
                summary = self._json_object(p, f"partition {name!r} summary", summary)
                try:
                    self.store.commit_partition(staging, name, precipe, summary,
                                                data=data.get(name))
                except StoreError as e:
                    raise StageFailed(f"stage {p.name!r} failed: partition {name!r}: {e}") from None

            if jobs:
                self._call(p, "partitions batch", module.run_partitions, section, inputs, jobs,
                           done, **extras)
            return len(jobs)
        finally:
            for staging, _ in stagings.values():
                self.store.discard(staging)
            for lock in reversed(locks):
                lock.__exit__(None, None, None)

    # -- helpers ----------------------------------------------------------------------------
    def _import(self, p: StagePlan) -> Any:
        try:
            return importlib.import_module(p.spec.module)
        except Exception as e:  # noqa: BLE001 - reported as the stage's failure
            raise self._failure(p, "import", e) from None

    def _call(self, p: StagePlan, what: str, fn: Callable[..., Any], *args: Any,
              **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except PipelineError:
            raise
        except Exception as e:  # noqa: BLE001 - reported as the stage's failure
            raise self._failure(p, what, e) from None

    def _failure(self, p: StagePlan, what: str, e: BaseException) -> StageFailed:
        text = "".join(traceback.format_exception(e))
        log = self.store.write_log(p.name, p.key, f"stage {p.name} key {p.key} ({what})\n{text}")
        if self.debug:
            self.echo(text.rstrip())
        hint = f"\n  {os_error_hint(e, self.store.root)}" if isinstance(e, OSError) else ""
        return StageFailed(f"stage {p.name!r} failed: {type(e).__name__}: {e}{hint}\n"
                           f"  (traceback: {log})")

    def _json_object(self, p: StagePlan, what: str, value: Any) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise StageFailed(f"stage {p.name!r} failed: {what} must be a dict, "
                              f"got {type(value).__name__}")
        try:
            canonical_json(value)
        except (TypeError, ValueError) as e:
            raise StageFailed(f"stage {p.name!r} failed: {what} is not JSON: {e}") from None
        return value

    def _validate_outputs(self, p: StagePlan, raw: Any) -> dict[str, Any]:
        from pydantic import ValidationError

        raw = self._json_object(p, "the returned outputs", raw)
        try:
            model = self.table.outputs_model(p.name)
        except (ImportError, AttributeError) as e:
            raise StageFailed(f"stage {p.name!r} failed: no outputs schema ({e})") from None
        try:
            return model.model_validate(raw).model_dump(mode="json")
        except ValidationError as e:
            errs = "; ".join(f"{'.'.join(map(str, x['loc'])) or '<root>'}: {x['msg']}"
                             for x in e.errors())
            raise StageFailed(f"stage {p.name!r} failed: invalid outputs ({model.__name__}): "
                              f"{errs}") from None


class _Release:
    def __init__(self, lock: Any) -> None:
        self.lock = lock

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        self.lock.release()


def _parts_text(parts: dict[str, int] | None) -> str:
    if parts is None:
        return ""
    return "  partitions: " + ", ".join(f"{v} {k}" for k, v in parts.items())
