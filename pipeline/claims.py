"""The paper's claims C1–C7 (and C8, its conclusion's remedy, issue 13), each decided by confidence intervals: `pipeline table` writes
claims.md and claims.json beside Table I.

A claim is a list of *parts* (a figure against a threshold, or a paired difference between two
configurations on the same frames). A part is `reproduced` when its CI lies wholly on the side
the paper states, `contradicted` when it lies wholly on the other side, `inconclusive` when it
straddles the boundary or has no CI, or when a paired CI is at the edge (a bound's
Monte-Carlo interval holds 0, decision 0248). A claim is contradicted if any part is, reproduced if every
part is, inconclusive otherwise. Point estimates never decide. Paired differences come from the
score artifacts' per-frame counts (frame_stats.npz) and the same sequence-level bootstrap as
`score` (stages/captioning/bootstrap.py: sequences resampled within weather, frames within them).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from stages.captioning.table1 import ci_text

from . import framestats

REPRODUCED, CONTRADICTED, INCONCLUSIVE = "reproduced", "contradicted", "inconclusive"
HELD_OUT = ("fog", "lightsnow")
RADAR_FLOOR = 0.44      # C1: the paper's radar F1 in its worst condition
CAMERA_HALLUC = 0.9     # C1: the paper's camera hallucination in fog / light snow
NEAR_ZERO = 0.05        # C6: |F1 drop| within this margin counts as "≈ 0"
# The detection head (issue 13) is scored inside the score artifact of the captioner that shares
# its Stage-1 encoder: (head column, the variant whose score holds it, encoder label).
HEAD_COLUMNS = (("5ch-head", "5ch-json", "5ch"), ("66ch-head", "66ch-prose", "66ch"))


@dataclass
class Part:
    test: str                           # what is compared, in words
    value: float | None
    ci: list[float | None] | None
    verdict: str
    note: str = ""


@dataclass
class Claim:
    id: str
    statement: str
    paper: str                          # the paper's figures
    parts: list[Part] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        return combine([p.verdict for p in self.parts])

    def as_json(self) -> dict:
        return {"id": self.id, "statement": self.statement, "paper": self.paper,
                "verdict": self.verdict, "parts": [asdict(p) for p in self.parts]}


def combine(verdicts: list[str]) -> str:
    if not verdicts:
        return INCONCLUSIVE
    if CONTRADICTED in verdicts:
        return CONTRADICTED
    return REPRODUCED if all(v == REPRODUCED for v in verdicts) else INCONCLUSIVE


def side(ci: list | None, threshold: float = 0.0, above: bool = True) -> str:
    """The verdict of "the quantity is above (below) `threshold`" from its interval."""
    if not ci or None in ci:
        return INCONCLUSIVE
    lo, hi = ci
    if lo > threshold:
        return REPRODUCED if above else CONTRADICTED
    if hi < threshold:
        return CONTRADICTED if above else REPRODUCED
    return INCONCLUSIVE


def judged_part(test: str, value, ci: list | None, ci_mc: list | None,
                threshold: float = 0.0, above: bool = True, note: str = "") -> Part:
    """A part from a CI against `threshold` (`side`). A CI at the edge, one whose bound has a
    Monte-Carlo interval (`ci_mc`, `bootstrap.percentile_mc_interval`) that holds the
    threshold, decides nothing: which side the bound fell on is the draw's call (decision
    0248)."""
    verdict = side(ci, threshold, above)
    if verdict != INCONCLUSIVE and ci_mc and any(
            b is not None and b[0] <= threshold <= b[1] and b[0] < b[1] for b in ci_mc):
        verdict = INCONCLUSIVE
        note = "; ".join(filter(None, [note, "at the edge: a bound's Monte-Carlo interval "
                                       f"holds {threshold:g} (raise score.bootstrap)"]))
    return Part(test, value, ci, verdict, note)


def paired_part(test: str, d: dict, above: bool, note: str = "") -> Part:
    """A part from a paired difference (`bootstrap.paired_difference`) judged against 0."""
    return judged_part(test, d.get("diff"), d.get("ci"), d.get("ci_mc"), 0.0, above, note)


def near_zero(ci: list | None, margin: float = NEAR_ZERO) -> str:
    """"≈ 0": reproduced when the CI lies within ±margin, contradicted when it excludes 0."""
    if not ci or None in ci:
        return INCONCLUSIVE
    lo, hi = ci
    if -margin <= lo and hi <= margin:
        return REPRODUCED
    return CONTRADICTED if lo > 0 or hi < 0 else INCONCLUSIVE


@dataclass
class Evidence:
    """What the claims read: each variant's scores.json, its per-frame counts and its align
    outputs (linear probes), by variant name."""
    scores: Mapping[str, dict]
    frame_stats: Mapping[str, Path] = field(default_factory=dict)
    align: Mapping[str, dict] = field(default_factory=dict)
    n_boot: int = 1000
    seed: int = 0
    level: float = 0.95
    _loaded: dict = field(default_factory=dict)

    def _load(self, name: str):
        if name not in self._loaded:
            self._loaded[name] = framestats.load(self.frame_stats[name])
        return self._loaded[name]

    def paired(self, a: str, b: str, metric: str) -> dict | None:
        """metric(a) − metric(b) on the frames both scored: {"diff", "ci", "per_weather"}."""
        from stages.captioning.bootstrap import paired_difference

        if a not in self.frame_stats or b not in self.frame_stats:
            return None
        rows = framestats.paired(self._load(a), self._load(b))
        if rows is None:
            return None
        return paired_difference(*rows, self.n_boot, self.seed, self.level, metric)

    def weather(self, name: str, w: str, metric: str) -> tuple[Any, Any, Any]:
        """(value, CI, the CI bounds' Monte-Carlo intervals) of `metric` in weather `w`."""
        s = self.scores.get(name) or {}
        ci = s.get("ci") or {}
        return ((s.get("per_weather", {}).get(w) or {}).get(metric),
                (ci.get("per_weather", {}).get(w) or {}).get(metric),
                (((ci.get("mc") or {}).get("per_weather") or {}).get(w) or {}).get(metric))


def _missing(ev: Evidence, *names: str) -> list[Part]:
    return [Part(f"variant {n} is needed", None, None, INCONCLUSIVE, "not computed")
            for n in names if n not in ev.scores]


def _diff_part(ev: Evidence, a: str, b: str, metric: str, above: bool, test: str,
               weather: str | None = None) -> Part:
    d = ev.paired(a, b, metric)
    if d is not None and weather is not None:
        d = d["per_weather"].get(weather)
    if d is None:
        return Part(test, None, None, INCONCLUSIVE, "no paired frames")
    return paired_part(test, d, above)


def c1(ev: Evidence) -> Claim:
    c = Claim("C1", "Camera F1 collapses in fog and light snow (hallucination > 0.9) while "
              "radar stays >= 0.44 in every condition",
              "camera F1 0.04 (fog) / 0.07 (light snow); radar >= 0.44 everywhere")
    c.parts += _missing(ev, "camera", "5ch-json")
    if c.parts:
        return c
    for w in ev.scores["5ch-json"].get("per_weather", {}):
        c.parts.append(judged_part(f"5ch-json F1 in {w} >= {RADAR_FLOOR}",
                                   *ev.weather("5ch-json", w, "f1"), RADAR_FLOOR, True))
    for w in HELD_OUT:
        c.parts.append(_diff_part(ev, "5ch-json", "camera", "f1", True,
                                  f"F1 5ch-json − camera in {w} > 0", weather=w))
        c.parts.append(judged_part(f"camera hallucination in {w} > {CAMERA_HALLUC}",
                                   *ev.weather("camera", w, "hallucination"), CAMERA_HALLUC,
                                   True))
    return c


def c2(ev: Evidence) -> Claim:
    c = Claim("C2", "Aligned 5ch radar beats the camera baseline on F1 overall",
              "Table I: 5ch JSON above camera")
    c.parts += _missing(ev, "camera", "5ch-json") or [
        _diff_part(ev, "5ch-json", "camera", "f1", True, "F1 5ch-json − camera > 0")]
    return c


def c3(ev: Evidence) -> Claim:
    c = Claim("C3", "JSON captions with average pooling score F1 >= prose",
              "Table I: 5ch JSON above 5ch prose")
    c.parts += _missing(ev, "5ch-json", "5ch-prose") or [
        _diff_part(ev, "5ch-json", "5ch-prose", "f1", True, "F1 5ch-json − 5ch-prose > 0",)]
    if c.parts and c.parts[0].verdict == INCONCLUSIVE and c.parts[0].ci:
        c.parts[0].note = "a CI containing 0 cannot show >=; it does not contradict it either"
    return c


def c4(ev: Evidence) -> Claim:
    c = Claim("C4", "Cross-attention pooling lowers range MAE but also F1, against average "
              "pooling", "Table I: x-attn range MAE lower, F1 lower than avg")
    c.parts += _missing(ev, "5ch-json", "5ch-json-xattn") or [
        _diff_part(ev, "5ch-json-xattn", "5ch-json", "range_mae", False,
                   "range MAE x-attn − avg < 0"),
        _diff_part(ev, "5ch-json-xattn", "5ch-json", "f1", False, "F1 x-attn − avg < 0")]
    return c


def c5(ev: Evidence) -> Claim:
    c = Claim("C5", "66ch has better linear probes (count RMSE, bus/truck) but worse caption F1 "
              "than 5ch", "66ch probes better, caption F1 lower than 5ch")
    c.parts += _missing(ev, "5ch-prose", "66ch-prose")
    if c.parts:
        return c
    c.parts.append(_diff_part(ev, "66ch-prose", "5ch-prose", "f1", False,
                              "F1 66ch − 5ch (prose) < 0"))
    a66, a5 = ev.align.get("66ch-prose", {}), ev.align.get("5ch-prose", {})
    for key, test, lower in (("probe_count_rmse", "count-probe RMSE 66ch − 5ch < 0", True),
                             ("probe_bus_truck_acc", "bus/truck-probe accuracy 66ch − 5ch > 0",
                              False)):
        x, y = a66.get(key), a5.get(key)
        value = None if x is None or y is None else x - y
        c.parts.append(Part(test, value, None, INCONCLUSIVE,
                            "no CI: align reports the probes' val figures as point estimates"
                            + ("" if value is None else
                               f" (66ch {x:.3f}, 5ch {y:.3f}; the point estimate "
                               f"{'agrees' if (value < 0) == lower else 'disagrees'})")))
    return c


def c6(ev: Evidence) -> Claim:
    c = Claim("C6", "Without the projector's output LayerNorm the VLM ignores the radar "
              "(swap-test F1 drop ≈ 0)", "no-LayerNorm: captions identical for zeroed radar")
    c.parts += _missing(ev, "5ch-json", "5ch-json-nonorm")
    if c.parts:
        return c
    for name, test, judge in (
            ("5ch-json-nonorm", f"no LayerNorm: F1(real) − F1(zeros) within ±{NEAR_ZERO}",
             near_zero),
            ("5ch-json", "with LayerNorm: F1(real) − F1(zeros) > 0", None)):
        swap = ev.scores[name].get("swap_test") or {}
        drop = swap.get("f1_drop_zeros") or {}
        note = (f"swap verdict: {swap.get('verdict', 'not run')}; changed "
                f"{swap.get('changed_fraction_zeros', float('nan')):.2f} of captions")
        c.parts.append(paired_part(test, drop, True, note) if judge is None else
                       Part(test, drop.get("diff"), drop.get("ci"), judge(drop.get("ci")), note))
    return c


def c7(ev: Evidence) -> Claim:
    c = Claim("C7", "Without Stage-1 alignment (radar encoder trained from scratch in Stage 2) "
              "hallucination is higher and bearing/azimuth worse",
              "no-align: more hallucination, lower bearing accuracy, higher azimuth MAE")
    c.parts += _missing(ev, "5ch-json", "5ch-json-noalign") or [
        _diff_part(ev, "5ch-json-noalign", "5ch-json", "hallucination", True,
                   "hallucination no-align − aligned > 0"),
        _diff_part(ev, "5ch-json-noalign", "5ch-json", "bearing_acc", False,
                   "bearing accuracy no-align − aligned < 0"),
        _diff_part(ev, "5ch-json-noalign", "5ch-json", "azimuth_mae", True,
                   "azimuth MAE no-align − aligned > 0")]
    return c


def c8(ev: Evidence) -> Claim:
    c = Claim("C8", "A detection head over the same aligned encoder bypasses the captions' "
              "tokenisation: higher F1, lower range and azimuth MAE than the VLM",
              "§Limitations/§Conclusion (not measured in the paper): text range MAE "
              "10.9–16.6 m, azimuth 7–8°; 'a regression head or detection decoder over the "
              "same aligned embeddings would bypass these tokenization artifacts'")
    for head_name, source, _ in HEAD_COLUMNS:
        head = (ev.scores.get(source) or {}).get("head")
        if not head:
            continue
        mae = head.get("vs_model_mae") or {}
        for key, test, above in (
                ("vs_model", f"F1 {head_name} − {source} > 0", True),
                ("vs_prior", f"F1 {head_name} − prior > 0", True),
                ("range_mae", f"range MAE {head_name} − {source} < 0", False),
                ("azimuth_mae", f"azimuth MAE {head_name} − {source} < 0", False)):
            d = head.get(key) if key.startswith("vs_") else mae.get(key)
            if not d or d.get("diff") is None:
                note = ("prose captions state sectors, not degrees" if key == "azimuth_mae"
                        and d is not None else "not computed (score.bootstrap 0?)")
                c.parts.append(Part(test, None, None, INCONCLUSIVE, note))
                continue
            c.parts.append(paired_part(test, d, above))
    if not c.parts:
        c.parts.append(Part("a detection head is needed", None, None, INCONCLUSIVE,
                            f"no score of {', '.join(s for _, s, _ in HEAD_COLUMNS)} has a "
                            "head section (detect.enabled: true)"))
    return c


CLAIMS: tuple[Callable[[Evidence], Claim], ...] = (c1, c2, c3, c4, c5, c6, c7, c8)


def evaluate(ev: Evidence) -> list[Claim]:
    return [f(ev) for f in CLAIMS]


def _num(v, digits: int = 3) -> str:
    return "—" if v is None else f"{v:+.{digits}f}" if digits < 0 else f"{v:.{digits}f}"


def render_markdown(claims: list[Claim], meta: dict) -> str:
    lines = ["# The paper's claims on this run", "",
             f"Split scored: **{meta.get('split', '?')}** · CIs: {meta.get('level', 0.95):.0%}, "
             f"{meta.get('replicates', '?')} bootstrap replicates resampling "
             f"{meta.get('unit', '?')} · sequences per weather: "
             f"{meta.get('sequences_per_weather', {})}", "",
             "A verdict is decided by CIs, never by a point estimate: *reproduced* when every "
             "part's CI lies on the paper's side, *contradicted* when any part's CI lies on the "
             "other side, *inconclusive* otherwise (pipeline/claims.py). The CIs resample the "
             "scored sequences and frames of one trained model per configuration: they hold "
             "no training-seed noise, so a verdict that a second seed would not repeat can "
             "still read *reproduced* (rerun with another `*.seed` to check: `pipeline compare "
             "--seeds align.seed,detect.seed,finetune.seed=0,1,2`, `bench/seed_report.py`; "
             "docs/results/seeds-ce7ad76 has the demo default over three seeds). Weather figure: "
             "table1_weather.png.", "",
             "| Claim | Verdict | Paper | This run (point [CI]) |", "|---|---|---|---|"]
    for c in claims:
        first = next((p for p in c.parts if p.value is not None), None)
        fig = "—" if first is None else f"{first.test}: {first.value:.3f}{ci_text(first.ci, 3)}"
        lines.append(f"| **{c.id}** {c.statement} | **{c.verdict}** | {c.paper} | {fig} |")
    lines.append("")
    for c in claims:
        lines += [f"## {c.id} — {c.verdict}", "", c.statement + ".", "",
                  "| Part | Value | CI | Verdict | Note |", "|---|---|---|---|---|"]
        for p in c.parts:
            ci = "—" if not p.ci or None in p.ci else f"[{p.ci[0]:.3f}, {p.ci[1]:.3f}]"
            lines.append(f"| {p.test} | {_num(p.value)} | {ci} | {p.verdict} | {p.note} |")
        lines.append("")
    return "\n".join(lines)


def write(claims: list[Claim], meta: dict, out_dir: Path) -> list[Path]:
    from stages.common.jsonl import write_json, write_text

    md, js = Path(out_dir) / "claims.md", Path(out_dir) / "claims.json"
    write_text(md, render_markdown(claims, meta))
    write_json(js, {**meta, "claims": [c.as_json() for c in claims]})
    return [md, js]
