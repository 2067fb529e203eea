"""`pipeline sweep`: the trained models on fresh test sequences at each level of a weather's
severity, with no training stage run (decision 0210).

A level is `len(routes)` new test sequences: each re-drives one test route (its road, light and
traffic, stages/kradar/scene.py) in the swept weather at that severity (`simulate.scenes`), so
the levels of one route differ only in the weather. A level is an ordinary config (the base
config + the level's scenes as the test split) run through the ordinary runner: its sequences
are new `simulate`/`ingest`/`project`/`captions` partitions, then `decode` and `score`; every
other stage reads train/val only (decision 0130), so its key is the base config's and it must
already be in the store. Nothing is cached on the side: a level computed before is found by
its keys, so adding a level computes only that level.
"""
from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError, PipelineError

# family -> (scene weather label(s), unit, held-out label whose test sequences are the routes)
FAMILIES = {"fog": ("visibility in metres (lower = denser)", "fog"),
            "snow": ("snowfall rate in mm/h water equivalent (higher = denser)", "lightsnow")}
# Stages that apply trained models to the sweep's frames (besides the per-sequence stages that
# cover the test split): the only ones a sweep may run.
EVALUATION_STAGES = ("decode", "detect_predict", "score")
# Overrides every level adds: decode captions only the level's (test) sequences, not val
# again; the swap test is the main run's question, not the sweep's.
LEVEL_SETS = ("decode.splits=[test]", "decode.swap_test=false", "score.split=test")


@dataclass(frozen=True)
class Model:
    name: str
    overrides: tuple[str, ...]
    description: str


def camera_model() -> Model:
    from .table import PAPER_VARIANTS

    v = next(v for v in PAPER_VARIANTS if v.name == "camera")
    return Model("camera", v.overrides, v.description)


def parse_levels(text: str, weather: str) -> list[float]:
    """'2000,500,200' -> [2000.0, 500.0, 200.0] (in the weather's unit); errors name the value."""
    unit = FAMILIES[weather][0]
    items = [t.strip() for t in (text or "").split(",")]
    if not any(items):
        raise PipelineError(f"--levels: no level given (comma-separated {unit}, e.g. "
                            f"{'2000,500,200,100,50' if weather == 'fog' else '0.5,1,2,4,8'})")
    levels: list[float] = []
    for item in items:
        try:
            v = float(item)
        except ValueError:
            raise PipelineError(f"--levels: {item!r} is not a number (expected comma-separated "
                                f"{unit})") from None
        if not math.isfinite(v) or v <= 0:
            raise PipelineError(f"--levels: {item!r} must be a positive {unit}")
        if v > 1_000_000:
            raise PipelineError(f"--levels: {item!r} is above the largest severity (1e6)")
        if v in levels:
            raise PipelineError(f"--levels: {item!r} is given twice")
        levels.append(v)
    return levels


def scene_weather(weather: str, level: float) -> str:
    """The K-RADAR weather label a level's sequences carry (description.txt): fog for fog; for
    snow the nearer (in log rate) of lightsnow and heavysnow."""
    if weather == "fog":
        return "fog"
    from stages.kradar.weather import NAMED_SEVERITY

    light, heavy = NAMED_SEVERITY["lightsnow"][1], NAMED_SEVERITY["heavysnow"][1]
    return "lightsnow" if level <= math.sqrt(light * heavy) else "heavysnow"


def sequence_id(weather: str, level: float, route: int) -> int:
    """A stable id in [500000, 1000000) for (weather, level, route): independent of the other
    levels, so adding a level leaves every other level's sequences (and keys) alone."""
    digest = hashlib.sha256(f"sweep:{weather}:{level!r}:{route}".encode()).digest()
    return 500_000 + int.from_bytes(digest[:8], "big") % 500_000


def severity_axis(weather: str, level: float) -> float:
    """The x of the slope: decades of severity (fog: -log10 visibility, snow: log10 rate)."""
    return -math.log10(level) if weather == "fog" else math.log10(level)


@dataclass
class SweepRequest:
    weather: str
    levels: Sequence[float]
    config: Path | None = None
    sets: Sequence[str] = ()
    store: Any = None                       # artifacts.store.Store
    routes: Sequence[int] | None = None     # None: the test split's sequences of the weather
    camera: bool = True
    table: Any = None
    echo: Callable[[str], None] = field(default=lambda line: None)

    def command(self, *args: str, sets: Sequence[str] = ()) -> str:
        from .config import command_line

        return command_line(*args, config=self.config or None, sets=(*self.sets, *sets),
                            store=None if self.store is None else self.store.root)


def _load(req: SweepRequest, sets: Sequence[str], what: str):
    from .config import load_config

    try:
        return load_config(req.config, [*req.sets, *sets], model=req.table.config_model,
                           default=req.table.profile).config
    except ConfigError as e:
        raise ConfigError(f"{what}: {e}") from None


def resolve_routes(req: SweepRequest, cfg: Any) -> list[int]:
    """The routes re-driven at every level: `req.routes`, else the test split's sequences of
    the swept weather's held-out label. A train or val sequence is refused: its traffic was
    trained on (held out means held out)."""
    from stages.kradar.scene import conditions

    label = FAMILIES[req.weather][1]
    split = cfg.ingest.split
    if req.routes is None:
        routes = [s for s in split.test if conditions(s, cfg.simulate.seed).weather == label]
        if not routes:
            raise PipelineError(f"sweep: the test split ({split.test}) has no {label} sequence "
                                "to re-drive; pass --routes ID,ID (test sequences)")
        return routes
    for r in req.routes:
        where = split.of(r)
        if where in ("train", "val"):
            raise PipelineError(f"--routes: sequence {r} is in the {where} split: its traffic "
                                "was trained on; use test sequences (or new ids)")
        if r in cfg.simulate.scenes:
            raise PipelineError(f"--routes: sequence {r} is itself a scene (simulate.scenes)")
    return list(dict.fromkeys(req.routes))


def level_sets(req: SweepRequest, cfg: Any, level: float, routes: Sequence[int],
               head: bool) -> tuple[list[str], dict[int, int]]:
    """The `-s` items of one level, and its sequences (route -> sequence id)."""
    label = scene_weather(req.weather, level)
    ids = {r: sequence_id(req.weather, level, r) for r in routes}
    taken = set(cfg.ingest.split.train) | set(cfg.ingest.split.val) | set(cfg.ingest.split.test)
    clash = sorted(set(ids.values()) & (taken | set(cfg.simulate.scenes)))
    if clash or len(set(ids.values())) < len(ids):
        raise PipelineError(f"sweep: sequence id {clash or sorted(ids.values())} of level {level:g} "
                            "is taken; pass other --routes")
    scenes = {**{s: sc.model_dump(mode="json") for s, sc in cfg.simulate.scenes.items()},
              **{sid: {"route": r, "weather": label, "severity": level} for r, sid in ids.items()}}
    sets = [f"simulate.scenes={json.dumps(scenes)}",
            f"ingest.split.test={json.dumps(sorted(ids.values()))}", *LEVEL_SETS]
    reads_head = getattr(getattr(cfg, "finetune", None), "reads_head", False)
    if not head and "detect" in type(cfg).model_fields and not reads_head:
        sets.append("detect.enabled=false")     # Stage 2 on the head's tokens needs it on
    return sets, ids


def runnable(table: Any, cfg: Any, name: str) -> bool:
    """May a sweep run this stage? Per-sequence stages whose sequences include the test split
    (their new partitions are the sweep's sequences) and the evaluation stages; never a stage
    that trains."""
    spec = table.spec(name)
    if spec.per_sequence:
        return spec.sequences is not None or "test" in spec.reads(cfg)
    return name in EVALUATION_STAGES


def head_reason(table: Any, cfg: Any) -> str | None:
    """Why the detect head is not swept under this config (None: it is)."""
    if not getattr(getattr(cfg, "detect", None), "enabled", False):
        return "detect is disabled in the config in force (-s detect.enabled=true)"
    if "detect" in table.names and "test" in table.spec("detect").reads(cfg) \
            and "detect_predict" not in table.names:
        return ("detect trains and predicts the test split in one stage (its key covers the "
                "test split), so evaluating it on sweep sequences would retrain it; it is "
                "swept once its prediction is a stage of its own")
    return None


@dataclass
class LevelResult:
    level: float
    label: str
    sequences: dict[int, int]
    score_key: str
    actions: dict[str, str]
    scores: dict[str, Any] | None = None
    frame_stats: Path | None = None


def sweep(req: SweepRequest) -> dict[str, Any]:
    """Run the sweep; returns the sweep.json object (without writing it)."""
    from artifacts.codehash import CodeHasher

    from .plan import ancestors, enabled_stages, plan
    from .registry import load_table

    req.table = req.table or load_table()
    table = req.table
    if req.weather not in FAMILIES:
        raise PipelineError(f"--weather: {req.weather!r} is not swept (choose: "
                            f"{', '.join(FAMILIES)})")
    base = _load(req, (), "base config")
    if getattr(base.ingest, "source", "sim") != "sim":
        raise PipelineError("sweep: needs a simulating config (ingest.source: sim); the "
                            "severity is a simulator setting")
    routes = resolve_routes(req, base)
    why_no_head = head_reason(table, base)
    models = [Model("radar" if base.finetune.encoder != "camera" else "vlm", (),
                    f"the config in force (finetune.encoder={base.finetune.encoder})")]
    if req.camera and base.finetune.encoder != "camera":
        models.append(camera_model())
    hasher = CodeHasher(req.store.code_cache)
    base_keys = {n: p.key for n, p in plan(base, table, hasher).items()}

    # Plan every (model, level) first: config errors and missing models stop nothing half-run.
    planned: dict[str, list] = {}
    out_models: dict[str, dict[str, Any]] = {}
    for m in models:
        rows, missing, changed = [], {}, set()
        model_base = _load(req, m.overrides, f"model {m.name!r}")
        model_keys = {n: p.key for n, p in plan(model_base, table, hasher).items()}
        for level in req.levels:
            sets, ids = level_sets(req, model_base, level, routes, why_no_head is None)
            cfg = _load(req, (*m.overrides, *sets), f"model {m.name!r} level {level:g}")
            plans = plan(cfg, table, hasher)
            needed = ancestors(enabled_stages(cfg, table), "score")
            for n in needed:
                if runnable(table, cfg, n):
                    continue
                if model_keys.get(n) != plans[n].key:  # a training key moved: refuse
                    changed.add(n)
                elif not req.store.has(n, plans[n].key):
                    missing[n] = plans[n].key
            rows.append((level, sets, ids, cfg, plans, needed))
        entry: dict[str, Any] = {"description": m.description, "overrides": list(m.overrides)}
        out_models[m.name] = entry
        if changed:
            raise PipelineError(f"sweep: model {m.name!r}: the key of {sorted(changed)} changes "
                                "with the test split, so sweeping would retrain it (a stage "
                                "that trains must read train/val only; registry `reads`)")
        if missing:
            last = [n for n in needed if n in missing][-1]
            cmd = req.command("run", "--until", last, sets=m.overrides)
            alt = " (or `pipeline table --run --variant camera:...`)" if m.name == "camera" else ""
            entry.update(state="skipped", missing=sorted(missing),
                         reason=f"not trained in this store: {', '.join(sorted(missing))}",
                         command=cmd)
            req.echo(f"sweep: model {m.name!r} skipped: no {', '.join(sorted(missing))} in "
                     f"the store for its config; produce it with `{cmd}`{alt}")
            continue
        planned[m.name] = rows
        entry["named_condition"] = _named_condition(req, model_base, model_keys.get("score"))
    if not planned:
        raise PipelineError("sweep: no trained model to evaluate in this store (see above); "
                            "train one first, e.g. `" + req.command("run", "--until", "score")
                            + "`")

    ran: dict[str, int] = {}
    refs = {n: req.store.read_ref(n) for n in table.names}
    try:
        _run_levels(req, base, planned, routes, out_models, ran)
    finally:
        # The refs stay as the run the models came from left them, so `status` and `gc` keep
        # seeing that run (a level is an evaluation, recomputed from the store if collected).
        for n, ref in refs.items():
            now = req.store.read_ref(n)
            if ref and (not now or now.get("key") != ref.get("key")):
                req.store.write_ref(n, ref["key"], ref.get("recipe", {}),
                                    ref.get("code_modules", {}), ref.get("n_partitions"))
    training = sorted(n for n in ran if not runnable(table, base, n))
    from stages.kradar.weather import NAMED_SEVERITY

    return {
        "weather": req.weather, "unit": FAMILIES[req.weather][0],
        "levels": list(req.levels), "routes": routes,
        "sequences": {f"{lv:g}": {str(r): sequence_id(req.weather, lv, r) for r in routes}
                      for lv in req.levels},
        "config": {"config": str(req.config) if req.config else None, "sets": list(req.sets)},
        "level_overrides": list(LEVEL_SETS),
        "named": {w: v for w, (fam, v) in NAMED_SEVERITY.items() if fam == req.weather},
        "models": out_models,
        "head": {"state": "skipped", "reason": why_no_head} if why_no_head else
                {"state": "in scores (models.*.levels[].head)"},
        "ci": {"level": base.score.ci_level, "replicates": base.score.bootstrap,
               "unit": "sequence (per level: score's bootstrap; slope: routes paired across "
                       "levels, then frames)"},
        "stages_ran": ran, "training_stages_ran": training,
        "base_keys": {n: k[:12] for n, k in base_keys.items()},
    }


def _run_levels(req: SweepRequest, base: Any, planned: dict[str, list], routes: Sequence[int],
                out_models: dict[str, dict[str, Any]], ran: dict[str, int]) -> None:
    """Each planned (model, level) through the ordinary runner, allowed to run only the
    sweep's stages (`runnable`); fills `out_models` and counts the stages that ran."""
    from .runner import Runner

    table = req.table
    for name, rows in planned.items():
        levels = []
        for level, sets, ids, cfg, plans, needed in rows:
            score_key = plans["score"].key
            to_run = [n for n in needed if runnable(table, cfg, n)]
            fresh = req.store.has("score", score_key)
            req.echo(f"sweep: {name} {req.weather} {level:g}: "
                     f"{'cached' if fresh else 'computing'} ({len(ids)} sequences)")
            runner = Runner(req.store, cfg, table, plans, echo=req.echo)
            runner.run(to_run, needed)
            actions = {r.name: r.action for r in runner.results}
            for r in runner.results:
                if r.action == "ran":
                    ran[r.name] = ran.get(r.name, 0) + 1
            art = req.store.load("score", score_key)
            scores = json.loads(art.file("scores.json").read_text(encoding="utf-8"))
            stats = art.file("frame_stats.npz")
            levels.append(LevelResult(level, scene_weather(req.weather, level), ids, score_key,
                                      actions, scores, stats if stats.is_file() else None))
        out_models[name].update(state="present", **_summarise(req, base, levels, routes))


def _named_condition(req: SweepRequest, cfg: Any, score_key: str | None) -> dict | None:
    """The model's own test score on the swept weather's named held-out condition (the main
    run's sequences of that weather), if that score is in the store: the plot marks it."""
    from stages.kradar.weather import NAMED_SEVERITY

    label = FAMILIES[req.weather][1]
    if score_key is None or cfg.score.split != "test" or not req.store.has("score", score_key):
        return None
    s = json.loads(req.store.load("score", score_key).file("scores.json").read_text("utf-8"))
    m = s.get("per_weather", {}).get(label)
    if not m:
        return None
    ci = (s.get("ci") or {}).get("per_weather", {}).get(label, {})
    return {"weather": label, "severity": NAMED_SEVERITY[label][1], "score_key": score_key,
            "n_sequences": s.get("sequences_per_weather", {}).get(label),
            **{k: m.get(k) for k in ("f1", "hallucination")},
            **{f"{k}_ci": ci.get(k) for k in ("f1", "hallucination")}}


def _summarise(req: SweepRequest, base: Any, levels: list[LevelResult],
               routes: Sequence[int]) -> dict[str, Any]:
    rows = []
    for lv in levels:
        s = lv.scores
        overall, ci = s["overall"], (s.get("ci") or {}).get("overall", {})
        row = {"level": lv.level, "weather": lv.label, "score_key": lv.score_key,
               "sequences": [lv.sequences[r] for r in routes],
               "n_frames": overall.get("n_frames"), "n_sequences": len(lv.sequences),
               "actions": lv.actions}
        for k in ("f1", "hallucination", "precision", "recall", "range_mae"):
            row[k] = overall.get(k)
            row[f"{k}_ci"] = ci.get(k)
        row["prior_f1"] = s["baselines"]["prior"].get("f1")
        if s.get("head"):
            head_ci = (s["head"].get("ci") or {}).get("overall", {})
            row["head"] = {**{k: s["head"]["overall"].get(k) for k in ("f1", "hallucination")},
                           **{f"{k}_ci": head_ci.get(k) for k in ("f1", "hallucination")}}
        rows.append(row)
    return {"levels": rows, "slope": paired_slope(req.weather, levels, routes,
                                                  base.score.bootstrap, base.score.seed,
                                                  base.score.ci_level)}


def paired_slope(weather: str, levels: list[LevelResult], routes: Sequence[int], n_boot: int,
                 seed: int, ci_level: float, metric: str = "f1") -> dict[str, Any]:
    """The least-squares slope of `metric` against decades of severity, with a paired bootstrap:
    frame t of route r at every level is one row (the same objects, another weather), and a
    replicate resamples routes, then frames within them (captioning.bootstrap.
    sequence_replicates), for every level at once."""
    import numpy as np

    from stages.captioning.bootstrap import sequence_replicates
    from stages.captioning.metrics import metrics_from_sums

    out: dict[str, Any] = {"metric": metric, "x": ("-log10(visibility m)" if weather == "fog"
                                                   else "log10(snowfall mm/h)"),
                           "per": "decade of severity", "value": None, "ci": [None, None]}
    if len(levels) < 2 or any(lv.frame_stats is None for lv in levels):
        return out
    tables = []
    for lv in levels:
        z = np.load(lv.frame_stats)
        route_of = {str(sid): r for r, sid in lv.sequences.items()}
        keys = [(route_of.get(str(s)), str(f).split("/", 1)[1])
                for s, f in zip(z["seq"], z["frame_id"])]
        tables.append(dict(zip(keys, z["stats"])))
    common = [k for k in tables[0] if all(k in t for t in tables[1:]) and k[0] is not None]
    if not common:
        return out
    stats = np.stack([np.concatenate([t[k] for t in tables]) for k in common])
    width = stats.shape[1] // len(levels)
    x = np.array([severity_axis(weather, lv.level) for lv in levels])

    def slopes(sums: np.ndarray) -> np.ndarray:  # (b, L*W) -> (b,)
        y = np.stack([metrics_from_sums(sums[:, i * width:(i + 1) * width])[metric]
                      for i in range(len(levels))], axis=1)
        xc = x - x.mean()
        ok = np.isfinite(y).all(axis=1)
        b = np.full(y.shape[0], np.nan)
        b[ok] = (y[ok] - y[ok].mean(axis=1, keepdims=True)) @ xc / (xc @ xc)
        return b

    point = slopes(stats.sum(0, keepdims=True))[0]
    out.update(value=None if not np.isfinite(point) else float(point),
               n_routes=len({k[0] for k in common}), n_frames_per_level=len(common))
    if n_boot:
        reps = sequence_replicates(stats, ["sweep"] * len(common), [k[0] for k in common],
                                   n_boot, seed)["sweep"]
        b = slopes(reps)
        b = b[np.isfinite(b)]
        if b.size:
            q = [(1 - ci_level) / 2 * 100, (1 + ci_level) / 2 * 100]
            out["ci"] = [float(v) for v in np.percentile(b, q)]
            out["level"] = ci_level
    return out


def write(result: dict[str, Any], out_dir: Path) -> list[Path]:
    """sweep.json and sweep_<weather>.png in out_dir."""
    from stages.common.jsonl import write_json

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / "sweep.json"]
    write_json(paths[0], result)
    if any(m.get("state") == "present" for m in result["models"].values()):
        paths.append(out_dir / f"sweep_{result['weather']}.png")
        plot(result, paths[1])
    return paths


def _fmt_slope(s: dict[str, Any]) -> str:
    if s.get("value") is None:
        return "slope n/a"
    lo, hi = s.get("ci") or (None, None)
    ci = "" if lo is None else f" [{lo:+.3f}, {hi:+.3f}]"
    return f"{s['value']:+.3f}{ci} F1/decade"


def _err(rows: list[dict], key: str) -> list[list[float]]:
    lo, hi = [], []
    for r in rows:
        v, ci = r.get(key), r.get(f"{key}_ci") or [None, None]
        ok = v is not None and ci[0] is not None
        lo.append(max(0.0, v - ci[0]) if ok else 0.0)
        hi.append(max(0.0, ci[1] - v) if ok else 0.0)
    return [lo, hi]


def plot(result: dict[str, Any], path: Path) -> None:
    """F1 and hallucination vs severity (CIs as error bars), the named conditions marked (and
    the main run's score on the named held-out condition, a star, where it is in the store)."""
    import os

    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, NullFormatter

    fog = result["weather"] == "fog"
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    colours = {"radar": "tab:blue", "vlm": "tab:blue", "camera": "tab:orange"}
    present = {n: m for n, m in result["models"].items() if m.get("state") == "present"}
    xs_all = list(result["levels"])
    for i, (name, m) in enumerate(present.items()):
        rows = sorted(m["levels"], key=lambda r: r["level"])
        xs = [r["level"] for r in rows]
        colour = colours.get(name, f"C{i + 2}")
        for ax, key in zip(axes, ("f1", "hallucination")):
            ys = [math.nan if r[key] is None else r[key] for r in rows]
            label = f"{name} ({_fmt_slope(m['slope'])})" if key == "f1" else name
            ax.errorbar(xs, ys, yerr=_err(rows, key), marker="o", capsize=3, label=label,
                        color=colour)
            named = m.get("named_condition")
            if named and named.get(key) is not None:
                ax.errorbar([named["severity"]], [named[key]], yerr=_err([named], key),
                            marker="*", ms=12, ls="none", color=colour, capsize=3,
                            label=f"{name}: main run, {named['weather']} test sequences"
                            if key == "f1" else None)
                xs_all.append(named["severity"])
        # The radar encoder's set-prediction head, scored on the same frames (score's `head`;
        # the camera model's scores carry the same head again: drawn once).
        heads = [(r["level"], r["head"]) for r in rows if r.get("head")]
        if heads and name in ("radar", "vlm"):
            for ax, key in zip(axes, ("f1", "hallucination")):
                ys = [math.nan if h.get(key) is None else h[key] for _, h in heads]
                ax.errorbar([x for x, _ in heads], ys, yerr=_err([h for _, h in heads], key),
                            marker="s", ls="--", capsize=3, color="tab:green",
                            label="radar: detection head (detect)" if key == "f1" else None)
        if i == 0 and any(r.get("prior_f1") is not None for r in rows):
            axes[0].plot(xs, [r.get("prior_f1") for r in rows], ls=":", color="grey",
                         label="prior (modal train caption)")
    lo, hi = min(xs_all) / 1.4, max(xs_all) * 1.4
    for ax, title in zip(axes, ("Class F1", "Hallucination rate (of predicted objects)")):
        ax.set_xscale("log")
        ax.set_xlim((hi, lo) if fog else (lo, hi))  # severity grows to the right
        ax.set_xticks(sorted(set(result["levels"])))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        for w, v in result["named"].items():
            if lo <= v <= hi:
                ax.axvline(v, color="grey", ls="--", lw=0.8)
                ax.annotate(w + (" (paper's held-out)" if w in ("fog", "lightsnow") else ""),
                            (v, 0.98), xycoords=("data", "axes fraction"), rotation=90,
                            va="top", ha="right", fontsize=8, color="grey")
        ax.set_xlabel(result["unit"])
        ax.set_ylabel(title)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    if not any(r.get("hallucination") is not None for m in present.values() for r in m["levels"]):
        axes[1].text(0.5, 0.5, "undefined: no model predicted any object", ha="center",
                     transform=axes[1].transAxes, color="grey")
    axes[0].legend(fontsize=7, loc="lower left")
    radar = next((m for n, m in present.items() if n in ("radar", "vlm")), None)
    slope = f" — radar F1 slope {_fmt_slope(radar['slope'])}" if radar else ""
    fig.suptitle(f"{result['weather']} severity sweep: {len(result['routes'])} route(s) per "
                 f"level, {result['ci']['level']:.0%} CIs over sequences{slope}", fontsize=10)
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    os.replace(tmp, path)
