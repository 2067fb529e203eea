"""The `pipeline` command line (design.md §3). Thin: parse options, call the runner/store,
print. Imports nothing heavy: a no-op `pipeline run` loads typer, pydantic, yaml and our small
modules only."""
from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from .errors import PipelineError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Run the staged radar-VLM pipeline over a content-addressed artifact "
                       "store: only what a config or code change touches is recomputed.")

ConfigOpt = Annotated[Optional[Path], typer.Option(
    "-c", "--config", help="YAML config file, or an embedded profile name: demo (the default), paper, test.")]
SetOpt = Annotated[Optional[list[str]], typer.Option(
    "-s", "--set", help="Override one key, value parsed as YAML: -s captions.top_k=3 "
                        "(repeatable).")]
StoreOpt = Annotated[Optional[Path], typer.Option(
    "--store", help="Store root (default: $PIPELINE_STORE, else ./.pipeline).")]
RemoteOpt = Annotated[Optional[str], typer.Option(
    "--remote", help="Remote store URL: a directory, file://..., s3://bucket/prefix "
                     "(default: $PIPELINE_REMOTE, else `remote:` in the config).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]


def _errors(fn):  # noqa: ANN001, ANN202
    """Print user-facing errors without a traceback and exit 1."""
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from artifacts.manifest import StoreError

        try:
            return fn(*args, **kwargs)
        except (PipelineError, StoreError) as e:
            print(str(e), file=sys.stderr)
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            raise typer.Exit(130) from None
        except OSError as e:  # read-only or full store, permissions: a message, not a traceback
            print(_os_error_message(e, kwargs.get("store")), file=sys.stderr)
            raise typer.Exit(1) from None
    return wrapper


def _os_error_message(e: OSError, store: Path | None) -> str:
    """'error: <path>: <reason>', what to do, and where the traceback went (the store's log
    directory, or the temp directory when the store cannot take it)."""
    import tempfile
    import traceback
    from datetime import datetime, timezone

    from artifacts.fsutil import atomic_write_text, os_error_hint

    text = "".join(traceback.format_exception(e))
    name = f"{datetime.now(timezone.utc):%Y%m%dT%H%M%S}-error-{os.getpid()}.log"
    log: Path | None = None
    for base in (_store(store).root / "logs", Path(tempfile.gettempdir())):
        try:
            atomic_write_text(base / name, text)
            log = base / name
            break
        except OSError:
            continue
    where = f"{e.filename}: " if e.filename else ""
    return (f"error: {where}{e.strerror or e}\n  {os_error_hint(e)}"
            + (f"\n  (traceback: {log})" if log else ""))


def _store(store: Path | None):  # noqa: ANN202
    from artifacts.store import DEFAULT_ROOT, Store

    return Store(store or os.environ.get("PIPELINE_STORE") or DEFAULT_ROOT)


def _load(config: Path | None, sets: list[str] | None, store: Path | None):  # noqa: ANN202
    """(stage table, loaded config, store, plans) for the commands that need keys."""
    from artifacts.codehash import CodeHasher

    from .config import load_config
    from .plan import plan
    from .registry import load_table

    table = load_table()
    loaded = load_config(config, sets or [], model=table.config_model, default=table.profile)
    st = _store(store)
    plans = plan(loaded.config, table, CodeHasher(st.code_cache))
    return table, loaded, st, plans


def _remote(url: str | None, loaded: Any = None):  # noqa: ANN202
    url = url or os.environ.get("PIPELINE_REMOTE") or (loaded.remote if loaded else None)
    if not url:
        return None
    from artifacts.remote import Remote

    return Remote(url)


@app.command()
@_errors
def run(
    until: Annotated[Optional[str], typer.Option(help="Run this stage and everything it needs.")] = None,
    only: Annotated[Optional[str], typer.Option(help="Run only this stage (its inputs must exist).")] = None,
    from_: Annotated[Optional[str], typer.Option("--from", help="Run this stage and everything downstream.")] = None,
    config: ConfigOpt = None, set_: SetOpt = None, store: StoreOpt = None,
    force: Annotated[bool, typer.Option(help="Recompute the selected stages even if cached.")] = False,
    json_: JsonOpt = False, remote: RemoteOpt = None,
    debug: Annotated[bool, typer.Option(help="Print full tracebacks of failing stages.")] = False,
) -> None:
    """Bring stages up to date: each is cached, restored from the remote, or ran."""
    from .plan import enabled_stages, select
    from .runner import Runner

    table, loaded, st, plans = _load(config, set_, store)
    graph = enabled_stages(loaded.config, table)
    to_run, needed = select(graph, until=until, only=only, from_=from_)
    rem = _remote(remote, loaded)
    if rem is not None:  # a stage restored from the remote needs none of its inputs
        from .share import needed_with_remote

        needed = needed_with_remote(needed, graph, [until] if until else to_run,
                                    {n: p.key for n, p in plans.items()}, st, rem,
                                    force=to_run if force else ())
    runner = Runner(st, loaded.config, table, plans, remote=rem, force=force, debug=debug)
    try:
        runner.run(to_run, needed)
    finally:
        if json_:
            print(json.dumps({"stages": [r.as_json() for r in runner.results]}))


@app.command()
@_errors
def status(config: ConfigOpt = None, set_: SetOpt = None, store: StoreOpt = None,
           json_: JsonOpt = False,
           explain: Annotated[bool, typer.Option(help="Say why each stale stage is stale.")] = False,
           ) -> None:
    """Show whether each stage is fresh, stale or missing under the config (and why)."""
    from .status import status as compute

    _table, _loaded, st, plans = _load(config, set_, store)
    report = compute(st, plans)
    if json_:
        print(json.dumps(report))
        return
    for s in report["stages"]:
        print(f"{s['name']:<14} {s['state']:<8} {s['key'][:12]}")
        if explain:
            for c in s["causes"]:
                print(f"    {c['kind']:<7} {c['detail']}")


@app.command()
@_errors
def show(stage: Annotated[str, typer.Argument(help="Stage name.")],
         config: ConfigOpt = None, set_: SetOpt = None, store: StoreOpt = None,
         json_: JsonOpt = False) -> None:
    """Print the stage's current manifest (for the config; else its last committed one)."""
    _table, _loaded, st, plans = _load(config, set_, store)
    if stage not in plans:
        raise PipelineError(f"unknown or disabled stage {stage!r} (stages: {', '.join(plans)})")
    key = plans[stage].key
    if not st.has(stage, key):
        ref = st.read_ref(stage)
        if not ref or not st.has(stage, ref["key"]):
            raise PipelineError(f"stage {stage!r} has no artifact; run `pipeline run --until {stage}`")
        print(f"note: {stage} is stale; showing its last artifact {ref['key'][:12]}",
              file=sys.stderr)
        key = ref["key"]
    manifest = st.manifest(stage, key)
    manifest["path"] = str(st.artifact_dir(stage, key))
    if json_:
        print(json.dumps(manifest))
        return
    size = sum(f["size"] for f in manifest.get("files", {}).values())
    print(f"stage    {stage}\nkey      {key}\npath     {manifest['path']}\n"
          f"created  {manifest.get('created')}\nfiles    {len(manifest.get('files', {}))} "
          f"({size} bytes)\npartitions {len(manifest.get('partitions', {}))}\n"
          f"outputs  {json.dumps(manifest.get('outputs'), indent=2)}")


@app.command()
@_errors
def verify(store: StoreOpt = None, json_: JsonOpt = False) -> None:
    """Re-hash every stored file; exit 1 naming each corrupt artifact and file."""
    report = _store(store).verify()
    if json_:
        print(json.dumps(report))
    else:
        for p in report["problems"]:
            print(f"corrupt: {p['artifact']}: {p['file']}: {p['problem']}", file=sys.stderr)
        c = report["checked"]
        print(f"{'ok' if report['ok'] else 'FAILED'}: {c['artifacts']} artifacts, "
              f"{c['partitions']} partitions, {c['files']} files checked")
    if not report["ok"]:
        raise typer.Exit(1)


def parse_duration(text: str) -> float:
    """'30s', '15m', '12h', '7d', '2w' (or a bare number of seconds) -> seconds."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([smhdw]?)\s*", text)
    if not m:
        raise PipelineError(f"--older-than: cannot parse duration {text!r} (e.g. 7d, 12h, 30m)")
    return float(m[1]) * {"": 1, "s": 1, "m": 60, "h": 3600, "d": 86400, "w": 604800}[m[2]]


@app.command()
@_errors
def gc(older_than: Annotated[str, typer.Option(
           help="Only remove unreferenced artifacts older than this (e.g. 7d, 12h, 0s).")] = "7d",
       dry_run: Annotated[bool, typer.Option(help="List what would be removed.")] = False,
       store: StoreOpt = None, json_: JsonOpt = False,
       remote: Annotated[Optional[str], typer.Option(
           "--remote", help="Collect the remote at this URL instead of the local store: what no "
                            "ref of the remote reaches. A dry run unless --yes.")] = None,
       yes: Annotated[bool, typer.Option("--yes", help="With --remote: really remove.")] = False,
       ) -> None:
    """Remove artifacts no ref reaches (past the cutoff) and debris of dead writers."""
    if remote is not None:
        from artifacts.remote import Remote

        dry_run = dry_run or not yes
        removed = Remote(remote).gc(parse_duration(older_than), dry_run=dry_run)
    else:
        removed = _store(store).gc(parse_duration(older_than), dry_run=dry_run)
    if json_:
        print(json.dumps({"dry_run": dry_run, "removed": removed}))
        return
    verb = "would remove" if dry_run else "removed"
    for r in removed:
        print(f"{verb} {r['kind']} {r['path']} ({r['reason']})")
    print(f"{len(removed)} entries {verb}"
          + (" (a dry run: add --yes to remove them)" if remote is not None and dry_run else ""))


OnlyOpt = Annotated[Optional[list[str]], typer.Option(
    "--only", help="Only these stages (repeatable or comma-separated: --only project,teacher).")]
PartsOpt = Annotated[Optional[list[str]], typer.Option(
    "--partitions", help="Only these partitions (sequences) of partitioned stages, e.g. "
                         "--partitions 38,39; the artifact itself is not committed.")]
JobsOpt = Annotated[Optional[int], typer.Option(
    "--jobs", min=1, help="Concurrent transfers (default: $PIPELINE_REMOTE_JOBS, else 16).")]


def _need_remote(url: str | None, loaded: Any, jobs: int | None = None):  # noqa: ANN202
    rem = _remote(url, loaded)
    if rem is None:
        raise PipelineError("no remote: pass --remote URL or set $PIPELINE_REMOTE")
    if jobs:
        rem.jobs = jobs
    return rem


@app.command()
@_errors
def push(remote: RemoteOpt = None, store: StoreOpt = None,
         config: ConfigOpt = None, set_: SetOpt = None, only: OnlyOpt = None,
         partitions: PartsOpt = None, jobs: JobsOpt = None, json_: JsonOpt = False) -> None:
    """Upload the current artifact of every stage (and its partitions), digest-verified: only
    the files the remote lacks (one listing per stage), concurrently, the manifest last."""
    from .share import push as do_push, split_names

    loaded = None
    if not (remote or os.environ.get("PIPELINE_REMOTE")):  # else the config is not needed
        from .config import load_config
        from .registry import load_table

        table = load_table()
        loaded = load_config(config, set_ or [], model=table.config_model, default=table.profile)
    rem = _need_remote(remote, loaded, jobs)
    report = do_push(_store(store), rem, split_names(only), split_names(partitions),
                     echo=lambda line: print(line, file=sys.stderr, flush=True))
    if json_:
        print(json.dumps(report))


@app.command()
@_errors
def pull(remote: RemoteOpt = None, store: StoreOpt = None,
         config: ConfigOpt = None, set_: SetOpt = None, only: OnlyOpt = None,
         partitions: PartsOpt = None, jobs: JobsOpt = None, json_: JsonOpt = False) -> None:
    """Download every stage's artifact for the config from the remote (or only some stages or
    partitions), every file digest-verified before it is kept."""
    from .share import pull as do_pull, split_names

    _table, loaded, st, plans = _load(config, set_, store)
    rem = _need_remote(remote, loaded, jobs)
    report = do_pull(st, rem, {n: p.key for n, p in plans.items()}, split_names(only),
                     split_names(partitions),
                     echo=lambda line: print(line, file=sys.stderr, flush=True))
    if json_:
        print(json.dumps(report))


@app.command()
@_errors
def dag(config: ConfigOpt = None, set_: SetOpt = None,
        dvc: Annotated[bool, typer.Option("--dvc", help="Print the dvc.yaml the registry generates.")] = False,
        write: Annotated[bool, typer.Option(help="With --dvc: write dvc.yaml and params.yaml.")] = False,
        ) -> None:
    """Print the stage graph (stage <- inputs) for the config, or the generated dvc.yaml."""
    from .config import load_config
    from .plan import enabled_stages
    from .registry import load_table

    table = load_table()
    if dvc:
        from .dvcgen import dvc_yaml, params_yaml

        text = dvc_yaml(table)
        if write:
            Path("dvc.yaml").write_text(text)
            Path("params.yaml").write_text(params_yaml(table))
        else:
            print(text, end="")
        return
    loaded = load_config(config, set_ or [], model=table.config_model, default=table.profile)
    for name, inputs in enabled_stages(loaded.config, table).items():
        print(f"{name:<14} <- {', '.join(inputs) if inputs else '(none)'}")


@app.command()
@_errors
def table(
    variant: Annotated[Optional[list[str]], typer.Option(
        "--variant", help="NAME:key=value,key=value (repeatable; default: the paper's five "
                          "Table I configurations, the two ablations claims C6/C7 rest on "
                          "(5ch-json-nonorm, 5ch-json-noalign), the demo default's captioner on "
                          "the head's set predictions (5ch-json-detections), and the 5ch/66ch "
                          "head columns from the detect stage).")] = None,
    run_: Annotated[bool, typer.Option("--run", help="Compute missing variants through "
                                                     "`score` first.")] = False,
    out: Annotated[Path, typer.Option(help="Directory for table1.md, table1.json and "
                                           "table1_weather.png.")] = Path("."),
    config: ConfigOpt = None, set_: SetOpt = None, store: StoreOpt = None,
    json_: JsonOpt = False,
) -> None:
    """The paper's Table I: each variant's score (base config + its overrides) side by side,
    with the prior baseline, and per-weather bars. Exit 1 if any variant is missing or failed."""
    from .table import PAPER_VARIANTS, TableRequest, check_distinct, collect, parse_variant, write

    variants = [parse_variant(v) for v in variant] if variant else list(PAPER_VARIANTS)
    check_distinct(variants)
    req = TableRequest(config=config, sets=set_ or [], store=_store(store),
                       echo=lambda line: print(line, file=sys.stderr, flush=True))
    results = collect(req, variants, run=run_)
    written = write(results, req, out)
    if json_:
        print(json.dumps({"out": [str(p) for p in written],
                          "variants": [{"name": r.variant.name, "state": r.state,
                                        "score_key": r.key} for r in results]}))
    else:
        print("\n".join(f"wrote {p}" for p in written))
    absent = [r for r in results if r.scores is None]
    for r in absent:
        what = f"failed ({r.error.splitlines()[0]})" if r.error else "missing; compute it with"
        print(f"variant {r.variant.name} {what}: {req.run_command(r.variant)}", file=sys.stderr)
    if absent:
        if not run_:
            print("or run `pipeline table --run` (same options) to compute every missing "
                  "variant", file=sys.stderr)
        raise typer.Exit(1)


@app.command()
@_errors
def compare(
    variant: Annotated[list[str], typer.Option(
        "--variant", help="NAME:key=value,key=value, at least twice: the first is the base, "
                          "every later arm is compared with it (arm − base).")],
    model: Annotated[str, typer.Option(
        "--model", help="captioner (the score's captions) or head (the detection head's "
                        "captions, detect.enabled=true).")] = "captioner",
    seeds: Annotated[Optional[str], typer.Option(
        "--seeds", help="key.path=v1,v2,…: run every arm at each value and pair arm and base "
                        "seed by seed, e.g. --seeds finetune.seed=0,1,2; several keys take "
                        "each value together: --seeds align.seed,detect.seed,finetune.seed=0,1,2.")] = None,
    run_: Annotated[bool, typer.Option("--run", help="Compute missing arms through `score` "
                                                     "first.")] = False,
    config: ConfigOpt = None, set_: SetOpt = None, store: StoreOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Is one configuration better than another on the same frames? Paired sequence-level
    bootstrap CIs of arm − base (F1, range / azimuth MAE, hallucination), overall and per
    weather, on val unless -s score.split=test (then labelled report-only: val decides)."""
    from .compare import Seeds, compare_arms, render, split_of
    from .table import TableRequest, parse_variant

    arms = [parse_variant(v) for v in variant]
    sets, _ = split_of(set_ or [], arms)
    req = TableRequest(config=config, sets=sets, store=_store(store),
                       echo=lambda line: print(line, file=sys.stderr, flush=True))
    result, rounds = compare_arms(req, arms, model=model, run=run_,
                                  seeds=Seeds.parse(seeds) if seeds else None)
    if result is None:
        for r in (r for rnd in rounds for r in rnd if r.scores is None):
            what = f"failed ({r.error.splitlines()[0]})" if r.error else "missing; compute it with"
            print(f"arm {r.variant.name} {what}: {req.run_command(r.variant)}", file=sys.stderr)
        if not run_:
            print("or run `pipeline compare --run` (same options)", file=sys.stderr)
        raise typer.Exit(1)
    print(json.dumps(result) if json_ else render(result))


@app.command()
@_errors
def sweep(
    weather: Annotated[str, typer.Option(
        "--weather", help="The weather swept: fog (levels = visibility in metres, lower is "
                          "denser; the paper's fog is 50 m) or snow (levels = snowfall rate in "
                          "mm/h water equivalent; light snow 1.2, heavy snow 4).")] = "fog",
    levels: Annotated[str, typer.Option(
        "--levels", help="Comma-separated severities in the weather's unit, e.g. "
                         "--levels 2000,500,200,100,50 (fog, m) or 0.5,1,2,4,8 (snow, mm/h). "
                         "Each level is new test sequences; a level computed before is cached, "
                         "so adding one computes only it.")] = "2000,500,200,100,50",
    routes: Annotated[Optional[str], typer.Option(
        "--routes", help="Comma-separated test sequences re-driven at every level (their road, "
                         "light and traffic; default: the test split's fog / light-snow "
                         "sequences). Train/val sequences are refused.")] = None,
    camera: Annotated[bool, typer.Option(
        "--camera/--no-camera", help="Also sweep the camera baseline (the `camera` variant of "
                                     "`pipeline table`), if trained in the store.")] = True,
    out: Annotated[Path, typer.Option(help="Directory for sweep.json and "
                                           "sweep_<weather>.png.")] = Path("."),
    config: ConfigOpt = None, set_: SetOpt = None, store: StoreOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Evaluate the trained models on fresh simulated test sequences at each severity level of a
    weather, running no training stage: new simulate/ingest/project/captions partitions, then
    decode and score per level, through the ordinary store (decision 0210). A model not trained
    in the store (for the config in force) is skipped with the command that trains it; with no
    trained model at all the sweep fails. Writes sweep.json and a degradation plot (F1 and
    hallucination vs severity with sequence-level CIs, the radar's F1 slope per decade)."""
    from .sweep import FAMILIES, SweepRequest, parse_levels, sweep as do_sweep, write

    if weather not in FAMILIES:
        raise PipelineError(f"--weather: {weather!r} is not swept (choose: {', '.join(FAMILIES)})")
    try:
        route_ids = [int(r) for r in routes.split(",") if r.strip()] if routes else None
    except ValueError:
        raise PipelineError(f"--routes: expected comma-separated sequence ids, got {routes!r}") from None
    req = SweepRequest(weather, parse_levels(levels, weather), config=config, sets=set_ or [],
                       store=_store(store), routes=route_ids, camera=camera,
                       echo=lambda line: print(line, file=sys.stderr, flush=True))
    result = do_sweep(req)
    written = write(result, out)
    if json_:
        print(json.dumps({"out": [str(p) for p in written], "stages_ran": result["stages_ran"],
                          "training_stages_ran": result["training_stages_ran"],
                          "models": {n: m.get("state") for n, m in result["models"].items()}}))
        return
    for name, m in result["models"].items():
        if m.get("state") != "present":
            print(f"{name}: skipped ({m.get('reason')}); `{m.get('command')}`")
            continue
        cells = ", ".join(f"{r['level']:g}: {r['f1']:.3f}" if r["f1"] is not None else
                          f"{r['level']:g}: n/a" for r in m["levels"])
        s = m["slope"]
        ci = s.get("ci") or [None, None]
        slope = "n/a" if s["value"] is None else (
            f"{s['value']:+.3f}" + ("" if ci[0] is None else f" [{ci[0]:+.3f}, {ci[1]:+.3f}]"))
        print(f"{name}: F1 by level {cells}; slope {slope} F1 per decade of severity")
    print(f"stages ran: {result['stages_ran'] or 'none'}; training stages ran: "
          f"{len(result['training_stages_ran'])}")
    print("\n".join(f"wrote {p}" for p in written))


@app.command()
@_errors
def simulate(
    out_dir: Annotated[Path, typer.Argument(help="Where to write the K-RADAR-format tree.")],
    geometry: Annotated[str, typer.Option(help="Tesseract geometry: full | demo | test.")] = "demo",
    frames: Annotated[int, typer.Option(help="Frames per sequence.")] = 40,
    sequences: Annotated[Optional[str], typer.Option(
        help="Comma-separated sequence ids (default: the paper's 19 + the demo's extra "
             "train ones).")] = None,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """Write a simulated K-RADAR-format tree (the demo profile's data) to OUT_DIR."""
    if geometry not in ("full", "demo", "test"):
        raise PipelineError(f"--geometry must be full, demo or test, not {geometry!r}")
    try:
        seqs = [int(s) for s in sequences.split(",")] if sequences else None
    except ValueError:
        raise PipelineError(f"--sequences: expected comma-separated integers, got {sequences!r}") from None
    from stages.kradar.simulator import simulate_tree

    summary = simulate_tree(out_dir=out_dir, geometry=geometry, sequences=seqs,
                            frames_per_sequence=frames, seed=seed)
    print(json.dumps(summary, default=str))


def main() -> None:
    app()


if __name__ == "__main__":
    main()
