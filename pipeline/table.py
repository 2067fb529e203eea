"""`pipeline table`: the paper's Table I across configurations.

A *variant* is a named set of `-s` overrides applied on top of the base config (`-c`/`-s`). Each
variant's `score` artifact is looked up by its recipe key, so variants share every upstream
artifact they have in common (the store is content-addressed); `--run` computes the missing
ones through the ordinary runner. Light at import time: the CLI imports this module lazily and
the figure code imports matplotlib only when it draws.
"""
from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stages.captioning.table1 import fmt as _fmt
from stages.captioning.table1 import metric_rows

from .claims import HEAD_COLUMNS
from .errors import ConfigError, PipelineError


@dataclass(frozen=True)
class Variant:
    name: str                       # column header in table1.md
    overrides: tuple[str, ...]      # `key.path=value` items, applied after the base -s items
    description: str = ""


# The paper's Table I columns, in its order. Each variant states every axis the table varies
# (format, channels, pooling and its token grid, encoder), so a column means what its name says
# whatever the base profile; values equal to the demo defaults leave the recipe keys unchanged.
_AVG = ("align.pool=avg", "teacher.grid=[4,4]")
_LN = "align.output_norm=layernorm"
# The head is an axis too: a column whose head no table column shows states it off, else each
# trains one for nothing (three heads, ≈ 5 of the demo table's 38 minutes).
_NO_HEAD = "detect.enabled=false"
PAPER_VARIANTS: tuple[Variant, ...] = (
    Variant("camera", ("finetune.encoder=camera", "project.channels=5", "captions.format=json",
                       *_AVG, _LN, _NO_HEAD), "Camera, unfrozen ResNet-18 (baseline; no Stage 1)"),
    Variant("5ch-prose", ("finetune.encoder=radar", "project.channels=5",
                          "captions.format=prose", *_AVG, _LN, _NO_HEAD), "5ch +align, prose"),
    Variant("66ch-prose", ("finetune.encoder=radar", "project.channels=66",
                           "captions.format=prose", *_AVG, _LN, "detect.enabled=true"),
            "66ch +align, prose (+ the 66ch-head column)"),
    Variant("5ch-json", ("finetune.encoder=radar", "project.channels=5", "captions.format=json",
                         *_AVG, _LN, "detect.enabled=true"),
            "5ch JSON, avg pool (+ the 5ch-head column)"),
    Variant("5ch-json-xattn", ("finetune.encoder=radar", "project.channels=5",
                               "captions.format=json", "align.pool=xattn", "teacher.grid=[8,4]",
                               _LN, _NO_HEAD), "5ch JSON, x-attn (32 queries)"),
    # The two ablations the paper's claims C6 and C7 rest on (pipeline/claims.py).
    Variant("5ch-json-nonorm", ("finetune.encoder=radar", "project.channels=5",
                                "captions.format=json", *_AVG, "align.output_norm=none", _NO_HEAD),
            "5ch JSON, avg pool, no projector output LayerNorm"),
    Variant("5ch-json-noalign", ("finetune.encoder=radar_scratch", "project.channels=5",
                                 "captions.format=json", *_AVG, _LN, _NO_HEAD),
            "5ch JSON, avg pool, radar encoder trained from scratch in Stage 2 (no Stage 1)"),
    # Beyond the paper: the demo default, Stage 2 on the head's set predictions (decision 0233).
    Variant("5ch-json-detections", ("finetune.encoder=radar_detections", "project.channels=5",
                                    "captions.format=json", *_AVG, _LN, "detect.enabled=true"),
            "5ch JSON, Stage 2 reading the detection head's set predictions (beyond the paper)"),
)

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")


def split_overrides(text: str) -> list[str]:
    """'a.b=1,c.d=[8,4]' -> ['a.b=1', 'c.d=[8,4]']: commas inside brackets, braces or quotes
    belong to the value (YAML flow lists like teacher.grid=[8,4])."""
    items, buf, depth, quote = [], [], 0, ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append("".join(buf))
            buf = []
            continue
        buf.append(ch)
    items.append("".join(buf))
    return [i.strip() for i in items if i.strip()]


def check_distinct(variants: Sequence[Variant]) -> None:
    """Variants are told apart by name (columns, arms): two of one name are refused."""
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise PipelineError(f"--variant: names must be distinct, got {', '.join(names)}")


def parse_variant(text: str) -> Variant:
    """`NAME:key=value,key=value` (or `NAME:` for the base config itself) -> Variant."""
    name, sep, rest = text.partition(":")
    name = name.strip()
    if not sep or not _NAME.fullmatch(name):
        raise PipelineError(f"--variant {text!r}: expected NAME:key=value,key=value (NAME: "
                            "letters, digits, '_.+-'; e.g. --variant cam:finetune.encoder=camera)")
    overrides = split_overrides(rest)
    for item in overrides:
        if "=" not in item:
            raise PipelineError(f"--variant {text!r}: override {item!r} is not key.path=value")
    return Variant(name, tuple(overrides))


@dataclass
class VariantResult:
    variant: Variant
    key: str | None = None              # the variant's score recipe key
    scores: dict[str, Any] | None = None  # its scores.json, if computed
    error: str | None = None            # why it could not be computed (with --run)
    frame_stats: Path | None = None     # its per-frame counts (paired comparisons, claims)
    head_frame_stats: Path | None = None  # the same for its head's captions, if scored
    align: dict[str, Any] | None = None   # its align artifact's metrics (linear probes)

    @property
    def state(self) -> str:
        return "present" if self.scores is not None else "failed" if self.error else "missing"


@dataclass
class TableRequest:
    """The base config (as for `pipeline run`) and the store the variants are looked up in."""
    config: Path | None = None
    sets: Sequence[str] = ()
    store: Any = None                   # artifacts.store.Store
    table: Any = None                   # pipeline.registry.StageTable (None: the default)
    echo: Callable[[str], None] = field(default=lambda line: None)

    def run_command(self, variant: Variant) -> str:
        """The `pipeline run` command that computes one variant's score."""
        from .config import command_line

        return command_line("run", "--until", "score", config=self.config or None,
                            sets=(*self.sets, *variant.overrides),
                            store=None if self.store is None else self.store.root)


def _plans(req: TableRequest, variant: Variant):
    from artifacts.codehash import CodeHasher

    from .config import load_config
    from .plan import plan
    from .registry import load_table

    table = req.table or load_table()
    try:
        loaded = load_config(req.config, [*req.sets, *variant.overrides],
                             model=table.config_model, default=table.profile)
    except ConfigError as e:
        raise ConfigError(f"variant {variant.name!r}: {e}") from None
    plans = plan(loaded.config, table, CodeHasher(req.store.code_cache))
    if "score" not in plans:
        raise PipelineError(f"variant {variant.name!r}: the config has no enabled 'score' stage")
    return table, loaded, plans


def collect(req: TableRequest, variants: Sequence[Variant], *, run: bool = False
            ) -> list[VariantResult]:
    """Each variant's scores.json from the store; with `run`, compute missing ones first (a
    variant that fails is reported and the others still run)."""
    from .plan import enabled_stages, select
    from .runner import Runner

    # Plan every variant first: a config error stops the command before anything runs.
    planned = [(v, *_plans(req, v)) for v in variants]
    results = []
    for v, table, loaded, plans in planned:
        res = VariantResult(v, key=plans["score"].key)
        results.append(res)
        if run and not req.store.has("score", res.key):
            req.echo(f"variant {res.variant.name}: {' '.join(res.variant.overrides) or '(base)'}")
            to_run, needed = select(enabled_stages(loaded.config, table), until="score")
            try:
                Runner(req.store, loaded.config, table, plans, echo=req.echo).run(to_run, needed)
            except PipelineError as e:
                res.error = str(e)
                req.echo(f"variant {res.variant.name} failed: {e}")
                continue
        if req.store.has("score", res.key):
            art = req.store.load("score", res.key)
            res.scores = json.loads(art.file("scores.json").read_text(encoding="utf-8"))
            stats, head = art.file("frame_stats.npz"), art.file("head_frame_stats.npz")
            res.frame_stats = stats if stats.is_file() else None
            res.head_frame_stats = head if head.is_file() else None
        if "align" in plans and req.store.has("align", plans["align"].key):
            res.align = req.store.load("align", plans["align"].key).outputs.get("metrics")
    return results


# -- rendering -----------------------------------------------------------------------------------

def prior_columns(results: Sequence[VariantResult]) -> list[tuple[str, dict[str, Any]]]:
    """(label, scores.json) whose `prior` baseline to show: one per distinct prior caption
    (in practice one per caption format), labelled by its format."""
    seen: dict[tuple[str, str], VariantResult] = {}
    for r in results:
        if r.scores is not None:
            caption = (r.scores.get("prior_definition") or {}).get("caption", "")
            seen.setdefault((r.scores.get("format", "?"), caption), r)
    formats = [f for f, _ in seen]
    return [(f"prior ({fmt})" if formats.count(fmt) == 1 else f"prior ({fmt}, {r.variant.name})",
             r.scores) for (fmt, _), r in seen.items()]


def head_results(results: Sequence[VariantResult]) -> list[VariantResult]:
    """A column per detection head: the `head` section of its captioner's score artifact."""
    by_name = {r.variant.name: r for r in results if r.scores is not None}
    out = []
    for name, source, encoder in HEAD_COLUMNS:
        r = by_name.get(source)
        head = (r.scores or {}).get("head") if r else None
        if head:
            out.append(VariantResult(
                Variant(name, r.variant.overrides, f"set-prediction head (detect) on the "
                        f"{encoder} Stage-1 encoder of {source}; its JSON captions"),
                key=r.key, scores={**head, "format": "json (head)"}))
    return out


def render_markdown(results: Sequence[VariantResult], req: TableRequest) -> str:
    present = [r for r in results if r.scores is not None]
    priors = prior_columns(present)
    present += head_results(present)
    heads = [f"**{r.variant.name}**" for r in present] + [f"*{label}*" for label, _ in priors]
    lines = ["# Table I — detection metrics across configurations", "",
             "Caption-as-detection metrics of each configuration's `score` artifact on its "
             "scored (test) frames, in the layout of the paper's Table I. Bold = best "
             "configuration per row (prior columns excluded). — = not defined (azimuth MAE of "
             "prose captions, which state sectors, not degrees; precision and hallucination "
             "without predictions). Metric definitions: docs/captions.md.", ""]
    if present:
        lines += ["| | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|",
                  "| *format* | " + " | ".join(
                      [r.scores.get("format", "?") for r in present] +
                      [s.get("format", "?") for _, s in priors]) + " |"]
        lines += metric_rows([r.scores["overall"] for r in present],
                             [s["baselines"]["prior"] for _, s in priors])
        lines += ["| Frames | " + " | ".join(
                      [str(r.scores["overall"].get("n_frames")) for r in present] +
                      [str(s["baselines"]["prior"].get("n_frames")) for _, s in priors]) + " |",
                  "| Parse failures | " + " | ".join(
                      [_fmt(r.scores["overall"].get("parse_failure_rate"), 3) for r in present]
                      + ["—"] * len(priors)) + " |", ""]
        lines += _weather_table(present, priors)
        lines += gap_table(present)
        lines += ["## Configurations", ""]
        for r in present:
            swap = r.scores.get("swap_test") or {}
            swap_text = ("" if "changed_fraction_zeros" not in swap else
                         f"; swap test: {_fmt(swap['changed_fraction_zeros'], 2)} of captions "
                         f"change with a zeroed input, verdict: "
                         f"{swap.get('verdict', 'no CI')}")
            lines.append(f"* **{r.variant.name}** — {r.variant.description or 'custom'}: "
                         f"`{' '.join(r.variant.overrides) or '(base config)'}` · score "
                         f"`{r.key[:12]}`{swap_text}")
        for label, s in priors:
            d = s.get("prior_definition") or {}
            lines.append(f"* *{label}* — the most frequent non-empty train caption pattern "
                         f"(decision 0049): `{d.get('caption', '?')}`; train frames with an "
                         f"empty caption: {_fmt(d.get('train_empty_rate'), 3)}")
        lines.append("")
    else:
        lines += ["No configuration has a score artifact in this store yet.", ""]
    absent = [r for r in results if r.scores is None]
    if absent:
        lines += ["## Not computed", ""]
        for r in absent:
            why = f" (failed: {r.error.splitlines()[0]})" if r.error else ""
            lines.append(f"* **{r.variant.name}**{why}: `{req.run_command(r.variant)}`")
        lines.append("")
    return "\n".join(lines)


def _weather_table(present, priors) -> list[str]:
    weathers = list(dict.fromkeys(w for r in present for w in r.scores.get("per_weather", {})))
    heads = [r.variant.name for r in present] + [label for label, _ in priors]
    lines = ["## Per weather: Class F1 / hallucination", "",
             "| Weather | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]
    for w in weathers:
        cells = []
        for m in [r.scores.get("per_weather", {}).get(w) for r in present] + \
                 [s.get("baselines_per_weather", {}).get("prior", {}).get(w) for _, s in priors]:
            cells.append("—" if not m else
                         f"{_fmt(m.get('f1'), 3)} / {_fmt(m.get('hallucination'), 3)}")
        lines.append(f"| {w} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _gap_rows(present) -> list[dict]:
    by_name = {r.variant.name: r for r in present}
    rows = []
    for name, source, encoder in HEAD_COLUMNS:
        h, v = by_name.get(name), by_name.get(source)
        if h is None or v is None:
            continue
        head, probes = h.scores, h.scores.get("encoder_probes", {})
        vs = head.get("vs_model") or {}
        rows.append({"encoder": encoder, "head": name, "captioner": source,
                     "probe_count_rmse": probes.get("probe_count_rmse"),
                     "probe_count_rmse_mean_baseline": probes.get("probe_count_rmse_mean_baseline"),
                     "probe_bus_truck_acc": probes.get("probe_bus_truck_acc"),
                     "head_count_rmse": head.get("counting", {}).get("count_rmse"),
                     "vlm_count_rmse": head.get("model_counting", {}).get("count_rmse"),
                     "head_bus_truck_acc": head.get("counting", {}).get("bus_truck_acc"),
                     "vlm_bus_truck_acc": head.get("model_counting", {}).get("bus_truck_acc"),
                     **{f"{who}_{k}": src["overall"].get(k) for who, src in
                        (("head", head), ("vlm", v.scores))
                        for k in ("f1", "range_mae", "azimuth_mae")},
                     "f1_head_minus_vlm": vs.get("diff"), "f1_head_minus_vlm_ci": vs.get("ci"),
                     "ap_bev": (head.get("bev_ap") or {}).get("overall", {})})
    return rows


def gap_table(present) -> list[str]:
    """The encoder–VLM utilisation gap (paper Fig. 5): for one Stage-1 encoder, what linear
    probes read from it, what the detection head reads from it and what the VLM says."""
    rows = _gap_rows(present)
    if not rows:
        return []
    lines = ["## Utilisation gap: probes, head and VLM on the same Stage-1 encoder", "",
             "Probes: ridge on pooled encoder features, fitted on train, scored on val "
             "(`align`). Head and VLM: the scored frames. Count = objects in the FOV (the "
             "caption's stated count); bus/truck = a truck in the FOV / in the caption.", "",
             "| Encoder | probe count RMSE (mean baseline) | head count RMSE | VLM count RMSE | "
             "probe bus/truck acc | head | VLM | head F1 | VLM F1 | F1 head − VLM (paired CI) "
             "| head range MAE (m) | VLM | head az. MAE (°) | VLM | head BEV AP Sedan@0.3 |",
             "|---" * 15 + "|"]
    for r in rows:
        ci = r["f1_head_minus_vlm_ci"] or [None, None]
        lines.append(
            f"| {r['encoder']} | {_fmt(r['probe_count_rmse'], 2)} "
            f"({_fmt(r['probe_count_rmse_mean_baseline'], 2)}) | {_fmt(r['head_count_rmse'], 2)} "
            f"| {_fmt(r['vlm_count_rmse'], 2)} | {_fmt(r['probe_bus_truck_acc'], 3)} | "
            f"{_fmt(r['head_bus_truck_acc'], 3)} | {_fmt(r['vlm_bus_truck_acc'], 3)} | "
            f"{_fmt(r['head_f1'], 3)} | {_fmt(r['vlm_f1'], 3)} | "
            f"{_fmt(r['f1_head_minus_vlm'], 3)} ({_fmt(ci[0], 3)} to {_fmt(ci[1], 3)}) | "
            f"{_fmt(r['head_range_mae'], 1)} | {_fmt(r['vlm_range_mae'], 1)} | "
            f"{_fmt(r['head_azimuth_mae'], 1)} | {_fmt(r['vlm_azimuth_mae'], 1)} | "
            f"{_fmt(r['ap_bev'].get('Sedan@0.3'), 3)} |")
    return [*lines, ""]


def write_claims(results: Sequence[VariantResult], out_dir: Path) -> list[Path]:
    """claims.md and claims.json (pipeline/claims.py) from the variants present."""
    from . import claims

    present = [r for r in results if r.scores is not None]
    ci = next((r.scores.get("ci") for r in present if r.scores.get("ci")), {}) or {}
    res = ci.get("resampling", {})
    ev = claims.Evidence(
        scores={r.variant.name: r.scores for r in present},
        frame_stats={r.variant.name: r.frame_stats for r in present if r.frame_stats},
        align={r.variant.name: r.align for r in present if r.align},
        n_boot=int(res.get("replicates", 1000)), level=float(ci.get("level", 0.95)))
    splits = sorted({r.scores.get("split", "test") for r in present})
    meta = {"split": ", ".join(splits) or "?", "level": ev.level, "replicates": ev.n_boot,
            "unit": res.get("description", "?"),
            "sequences_per_weather": res.get("sequences_per_weather", {}),
            "variants": {r.variant.name: r.key for r in results}}
    return claims.write(claims.evaluate(ev), meta, out_dir)


def write(results: Sequence[VariantResult], req: TableRequest, out_dir: Path) -> list[Path]:
    """table1.md, table1.json, claims.md, claims.json and (with any variant present)
    table1_weather.png in out_dir."""
    from stages.common.jsonl import write_json, write_text

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / "table1.md", out_dir / "table1.json"]
    write_text(written[0], render_markdown(results, req))
    present = [r for r in results if r.scores is not None]
    priors = prior_columns(present)
    heads = head_results(present)
    write_json(written[1], {
        "variants": [{"name": r.variant.name, "overrides": list(r.variant.overrides),
                      "state": r.state, "score_key": r.key, "error": r.error,
                      "format": None if r.scores is None else r.scores.get("format"),
                      "overall": None if r.scores is None else r.scores["overall"],
                      "per_weather": None if r.scores is None else r.scores.get("per_weather")}
                     for r in results],
        "heads": [{"name": r.variant.name, "score_key": r.key, "overall": r.scores["overall"],
                   "per_weather": r.scores.get("per_weather"),
                   "bev_ap": r.scores.get("bev_ap")} for r in heads],
        "utilisation_gap": _gap_rows([*present, *heads]),
        "priors": [{"label": label, "definition": s.get("prior_definition"),
                    "overall": s["baselines"]["prior"],
                    "per_weather": s.get("baselines_per_weather", {}).get("prior")}
                   for label, s in priors]})
    if present:
        from stages.captioning.figures import variant_weather_bars

        path = out_dir / "table1_weather.png"
        shown = [*present, *heads]          # the head columns beside their captioners
        cis = {r.variant.name: r.scores.get("ci", {}).get("per_weather", {}) for r in shown}
        cis.update({label: s.get("baselines_ci", {}).get("prior", {}).get("per_weather", {})
                    for label, s in priors})
        n_seq = {w: n for r in present for w, n in r.scores.get("sequences_per_weather", {}).items()}
        variant_weather_bars({r.variant.name: r.scores.get("per_weather", {}) for r in shown},
                             {label: s.get("baselines_per_weather", {}).get("prior", {})
                              for label, s in priors}, path, cis, n_seq)
        written.append(path)
    written += write_claims(results, out_dir)
    return written
