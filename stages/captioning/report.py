"""report.md of the score stage: the paper's Table I layout, per weather, swap test, norms."""
from __future__ import annotations

from .table1 import ci_text as _ci
from .table1 import fmt as _fmt
from .table1 import metric_rows


def render(scores: dict, *, fmt: str, source: str, level: float) -> str:
    o, p = scores["overall"], scores["baselines"]["prior"]
    ci = scores.get("ci", {}).get("overall", {})
    pct = f"{level * 100:g}%"
    split = scores.get("split", "test")
    res = scores.get("ci", {}).get("resampling")
    ignored = scores.get("ignored_lines") or {}
    lines = [
        "# Caption-as-detection scores", "",
        f"Split: **{split}** · format: **{fmt}** · frames scored: **{o['n_frames']}** · "
        f"sequences: **{len(scores.get('per_sequence', {}))}** · predictions: `{source}`", "",
        *([f"Predictions lines ignored (not {split} frames): {ignored.get('other_split', 0)} of "
           f"other splits, {ignored.get('unknown', 0)} unknown frame ids.", ""]
          if any(ignored.values()) else []),
        f"CIs: {res['replicates']} bootstrap replicates resampling {res['description']}."
        if res else "CIs: none (score.bootstrap: 0).", "",
        f"Ground truth = the `{fmt}` captions (closest top-k objects in the FOV), parsed like "
        "the predictions. Metric definitions: docs/captions.md.", "",
        f"## Detection metrics (layout of the paper's Table I; model column: {pct} bootstrap CI)",
        "", "| | **This model** | **Prior baseline** |", "|---|---|---|"]
    lines += metric_rows([o], [p], cis=[ci])
    ps = scores.get("parse_status", {})
    lines += [f"| Parse failures | {_fmt(o['parse_failure_rate'], 3)} "
              f"(ok {ps.get('ok', 0)}, partial {ps.get('partial', 0)}, "
              f"failed {ps.get('failed', 0)}, missing {ps.get('missing', 0)}"
              + (f", no radar input {ps['no_input']}, scored empty" if ps.get("no_input") else "")
              + f") | {_fmt(p['parse_failure_rate'], 3)} |", "",
              *([f"{ps['missing']} frame(s) of the split had no line in the predictions file: "
                 "scored as empty predictions (counted `missing`).", ""]
                if ps.get("missing") else []),
              *_prior_note(scores.get("prior_definition")), "",
              *_versus_prior(o.get("f1"), p.get("f1"), scores.get("vs_prior"), pct),
              *_errors_versus_prior(scores.get("vs_prior_mae"), pct),
              *_weathers_versus_prior(scores, pct),
              "## Per weather", "",
              "| Weather | Sequences | Frames | F1 | Precision | Recall | Range MAE | "
              "Bearing acc. | Azimuth MAE | Hallucination | Prior F1 | Prior halluc. |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    wci = scores.get("ci", {}).get("per_weather", {})
    prior_w = scores.get("baselines_per_weather", {}).get("prior", {})
    n_seq = scores.get("sequences_per_weather", {})
    for w, m in scores["per_weather"].items():
        pw = prior_w.get(w, {})
        lines.append(
            f"| {w} | {n_seq.get(w, '?')} | {m['n_frames']} | {_fmt(m['f1'], 3)}{_ci(wci.get(w, {}).get('f1'), 3)} | "
            f"{_fmt(m['precision'], 3)} | {_fmt(m['recall'], 3)} | {_fmt(m['range_mae'], 1)} | "
            f"{_fmt(m['bearing_acc'], 3)} | {_fmt(m['azimuth_mae'], 1)} | "
            f"{_fmt(m['hallucination'], 3)} | {_fmt(pw.get('f1'), 3)} | "
            f"{_fmt(pw.get('hallucination'), 3)} |")
    few = [w for w, k in n_seq.items() if k < 3]
    lines += ["", "Per-weather CIs resample the weather's sequences, then frames within them."
              + (f" **{', '.join(few)}: fewer than 3 sequences** — the interval mostly reflects "
                 "frames of the same route(s) and says little about the weather." if few else ""),
              "", "## Per sequence", "",
              "| Sequence | Weather | Frames | F1 | Hallucination | Range MAE | Azimuth MAE "
              "| Prior range MAE | Prior azimuth MAE |", "|---|---|---|---|---|---|---|---|---|"]
    prior_seq = scores.get("baselines_per_sequence", {}).get("prior", {})
    weather_of = scores.get("sequence_weather", {})
    for s, m in scores["per_sequence"].items():
        p = prior_seq.get(s, {})
        lines.append(f"| {s} | {weather_of.get(s, '—')} | {m['n_frames']} | {_fmt(m['f1'], 3)} | "
                     f"{_fmt(m['hallucination'], 3)} | {_fmt(m.get('range_mae'), 1)} | "
                     f"{_fmt(m.get('azimuth_mae'), 2)} | {_fmt(p.get('range_mae'), 1)} | "
                     f"{_fmt(p.get('azimuth_mae'), 2)} |")
    lines += ["", "A weather's CI resamples its sequences. With three, a replicate that draws one "
              "sequence three times is 1 in 27 (3.7 %), so a model that clearly loses to the "
              "prior on any one of them keeps that weather's 95 % CI across 0 (decision 0235)."]
    lines += ["", "## Swap test (does the caption depend on the radar?)", ""]
    lines += _swap_section(scores.get("swap_test"))
    lines += ["", "## Token norms", ""]
    norms = scores.get("token_norms")
    if norms:
        lines += ["| Tokens | Mean L2 norm |", "|---|---|"]
        lines += [f"| {k} | {_fmt(v, 3)} |" for k, v in norms.items()]
        if norms.get("token_norm_projector") and norms.get("token_norm_embedding"):
            ratio = norms["token_norm_projector"] / norms["token_norm_embedding"]
            lines += ["", f"Projector output / text embedding norm ratio: **{ratio:.2f}** "
                      "(far from 1 is the paper's token-norm mismatch)."]
    else:
        lines.append("Not reported by the decode stage.")
    return "\n".join(lines) + "\n"


def _prior_note(prior: dict | None) -> list[str]:
    if not prior:
        return []
    pattern = ", ".join(prior["pattern"]) or "no objects"
    return [f"Prior baseline = the most frequent non-empty train-split caption pattern "
            f"({pattern}: {prior['pattern_frames']} of {prior['train_frames']} train frames), "
            f"with its median ranges, azimuths and count, predicted for every frame: "
            f"`{prior['caption']}`. Train frames with an empty caption: "
            f"{prior['train_empty_rate']:.1%} (decision 0049)."]


def _versus_prior(f1, prior_f1, paired: dict | None, pct: str) -> list[str]:
    """Does the model beat the prior floor? Judged by the paired bootstrap CI of the F1
    difference (`scores["vs_prior"]`: both scored on the same resampled frames)."""
    if f1 is None or prior_f1 is None:
        return []
    line = f"Model F1 − prior F1 = **{f1 - prior_f1:+.3f}**"
    interval = (paired or {}).get("ci")
    if not interval or None in interval:
        return [f"{line} (no CI computed to judge it by).", ""]
    lo, hi = interval
    line += (f" (paired {pct} CI [{lo:+.3f}, {hi:+.3f}]; the model is better in "
             f"{paired['p_better'] * 100:.0f}% of bootstrap resamples)")
    edge = edge_note(paired)
    if lo > 0:
        return [f"{line}: above the prior{edge}.", ""]
    if hi < 0:
        return [f"> **WARNING — BELOW THE PRIOR.** {line}{edge}.", ""]
    return [f"> **WARNING — NOT DISTINGUISHABLE FROM THE PRIOR.** {line}: on these frames the "
            "model is not reliably better than always predicting the most frequent train "
            f"caption pattern{edge}.", ""]


def edge_note(paired: dict | None, digits: int = 3, short: bool = False) -> str:
    """'' unless the paired CI is at the edge (`bootstrap.paired_difference`'s `edge`): a bound
    whose Monte-Carlo interval holds 0, so more replicates may move it across 0."""
    if not (paired or {}).get("edge"):
        return ""
    if short:
        return " (at the edge: a bound's Monte-Carlo interval holds 0)"
    shown = "; ".join(f"[{a:+.{digits}f}, {b:+.{digits}f}]" for a, b in paired["ci_mc"])
    return (f" — **at the edge**: the bounds' Monte-Carlo intervals ({shown}) hold 0, so "
            "whether this CI excludes 0 is the bootstrap draw's call; rerun with a larger "
            "`score.bootstrap` before reading it as settled")


def _errors_versus_prior(paired: dict | None, pct: str) -> list[str]:
    """Range / azimuth MAE, model − prior, by the paired CI (`scores["vs_prior_mae"]`): lower
    is better, so the model localises better only when the whole interval lies below 0."""
    lines = []
    for key, label, unit in (("range_mae", "Range MAE", " m"), ("azimuth_mae", "Azimuth MAE", "°")):
        d = (paired or {}).get(key) or {}
        if d.get("diff") is None:
            continue
        lo, hi = d.get("ci") or (None, None)
        text = f"{label} model − prior = **{d['diff']:+.1f}{unit}**"
        if lo is None or hi is None:
            lines.append(f"* {text} (no CI).")
            continue
        verdict = ("below the prior's" if hi < 0 else "above the prior's" if lo > 0
                   else "not distinguishable from the prior's")
        lines.append(f"* {text} (paired {pct} CI [{lo:+.1f}, {hi:+.1f}]): {verdict}"
                     f"{edge_note(d, 2)}.")
    return lines + [""] if lines else []


def _weathers_versus_prior(scores: dict, pct: str) -> list[str]:
    """Per weather, model − prior by the same paired CIs: a claim about a weather (the held-out
    fog and light snow above all) is read here, not from the overall figures."""
    mae = scores.get("vs_prior_mae") or {}
    table = paired_weather_table(
        [("F1 − prior", scores.get("vs_prior"), True, 3),
         ("Range MAE − prior (m)", mae.get("range_mae"), False, 1),
         ("Azimuth MAE − prior (°)", mae.get("azimuth_mae"), False, 1)],
        scores.get("sequences_per_weather", {}))
    if not table:
        return []
    return [f"Per weather, model − prior (paired {pct} CIs over the weather's sequences; F1: "
            "above 0 is better, errors: below 0 is better):", "", *table, ""]


def paired_side(d: dict, higher: bool) -> str | None:
    """"better" / "worse" when a paired difference's CI excludes 0 on that side (`higher`:
    above 0 is better), else None (it holds 0, or has no CI)."""
    lo, hi = d.get("ci") or (None, None)
    if lo is None or hi is None:
        return None
    better, worse = (lo > 0, hi < 0) if higher else (hi < 0, lo > 0)
    return "better" if better else "worse" if worse else None


def paired_cell(d: dict, higher: bool, digits: int) -> str:
    """One paired difference (`bootstrap.paired_difference`) as a table cell: the difference,
    its CI, whether the CI lies on the better side of 0 (`higher`: above 0 is better), the worse
    or holds it, and "(at the edge)" for a CI at the edge of its Monte-Carlo error."""
    if d.get("diff") is None:
        return "—"
    text = f"{d['diff']:+.{digits}f}"
    lo, hi = d.get("ci") or (None, None)
    if lo is None or hi is None:
        return text
    text += f" [{lo:+.{digits}f}, {hi:+.{digits}f}] " + (paired_side(d, higher) or "holds 0")
    return text + (" (at the edge)" if d.get("edge") else "")


def paired_weather_table(columns: list[tuple[str, dict | None, bool, int]],
                         sequences: dict) -> list[str]:
    """A markdown table of paired differences per weather: `columns` of (heading, a
    `bootstrap.paired_difference` result, whether higher is better, digits). Each cell says
    whether its CI lies on the better side of 0, the worse, or holds it, and marks a CI at the
    edge of its Monte-Carlo error. [] without per-weather figures."""
    weathers = list(((columns[0][1] or {}).get("per_weather") or {}))
    if not weathers:
        return []
    lines = ["| Weather | Sequences | " + " | ".join(c[0] for c in columns) + " |",
             "|---|---|" + "---|" * len(columns)]
    for w in weathers:
        cells = []
        for _, paired, higher, digits in columns:
            cells.append(paired_cell(((paired or {}).get("per_weather") or {}).get(w) or {},
                                     higher, digits))
        lines.append(f"| {w} | {sequences.get(w, '?')} | " + " | ".join(cells) + " |")
    return lines + ["", "\"at the edge\": a bound's Monte-Carlo interval holds 0, so more "
                    "replicates may move it across 0 (decision 0248)."]


def _swap_section(swap: dict | None) -> list[str]:
    if not swap:
        return ["Not run: the predictions did not come with swap-test predictions."]
    lines = ["| Radar input | Changed captions | F1 | F1(real) − F1(this) [CI] | Verdict |",
             "|---|---|---|---|---|"]
    for kind, label in (("zeros", "all zeros"), ("noise", "Gaussian noise")):
        drop = swap.get(f"f1_drop_{kind}") or {}
        ci = drop.get("ci")
        diff = "—" if drop.get("diff") is None else f"{drop['diff']:+.3f}"
        ci_text = "" if not ci or None in ci else f" [{ci[0]:+.3f}, {ci[1]:+.3f}]"
        lines.append(f"| {label} | {_fmt(swap[f'changed_fraction_{kind}'], 3)} | "
                     f"{_fmt(swap[f'f1_{kind}'], 3)} | {diff}{ci_text} | "
                     f"{swap.get(f'verdict_{kind}', '?')}{edge_note(drop, short=True)} |")
    verdict = swap.get("verdict")
    lines.append("")
    if verdict == "depends on the radar":
        lines.append("**The captions depend on the radar**: with either substitute input the F1 "
                     "drops, and the paired CI of the drop excludes 0.")
    elif verdict == "ignores the radar":
        lines.append("> **WARNING — THE CAPTIONS DO NOT DEPEND ON THE RADAR.** Replacing the "
                     "radar input changes under 5 % of the captions: the model generates from "
                     "its language prior, and its scores measure the prior, not radar perception.")
    elif verdict == "changed but not informative":
        lines.append("> **WARNING — CHANGED BUT NOT INFORMATIVE.** The captions change when the "
                     "radar input is replaced, but the F1 does not drop reliably (a paired CI "
                     "includes 0 or lies below it): the captions carry little radar information.")
    else:
        lines.append("No verdict: no bootstrap CI of the F1 drop (score.bootstrap: 0).")
    return lines
