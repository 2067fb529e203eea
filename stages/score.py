"""`score` stage: parse predicted captions and score them against the GT captions.

Writes scores.json, report.md, weather.png and qualitative.png (docs/captions.md).
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from artifacts.view import Artifact
from schemas.score import ScoreConfig
from stages.captioning import parse as parsing
from stages.common.jsonl import InputError, read_jsonl, write_json, write_text
from typing import Annotated, NotRequired, TypedDict
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `score` reads (stages/common/inputs.py); train (the prior
    baseline) + the scored split; decode's captions unless `score.predictions`; the head's
    predictions with `detect.enabled`."""
    ingest: Annotated[Artifact, Reads("train", "val", "test")]
    project: Annotated[Artifact, Reads("train", "val", "test")]
    captions: Annotated[Artifact, Reads("train", "val", "test")]
    decode: NotRequired[Artifact]
    detect_predict: NotRequired[Artifact]

_CAPTION_KEYS = ("frame_id", "seq", "split", "weather", "prose", "json", "n_objects",
                 "objects")
_TOKEN_NORMS = ("token_norm_projector", "token_norm_embedding")


# The paired model − prior differences score reports, from one set of replicates.
PAIRED_METRICS = ("f1", "range_mae", "azimuth_mae")
MISSING = "missing"  # parse_status of a frame of the split that the predictions file lacks


@dataclass
class Predictions:
    """A predictions file read against one split's frames."""
    texts: dict[str, str]       # frame_id -> generated text, for frames of the split
    other_split: int = 0        # lines for frames of other splits (ignored)
    unknown: int = 0            # lines for frame ids not in captions.jsonl (ignored)


def read_predictions(path: Path, split_ids: Mapping[str, object] | set[str],
                     known: Mapping[str, object] | set[str] = frozenset(),
                     split: str = "test") -> Predictions:
    """The lines of `path` for frames in `split_ids`; lines for other frames (of `known`, or
    unknown) are counted and ignored. A repeated frame id is an InputError naming both lines;
    no line for any frame of the split is an InputError too."""
    texts: dict[str, str] = {}
    first_line: dict[str, int] = {}
    other = unknown = 0
    for lineno, row in read_jsonl(path, ("frame_id", "text")):
        fid = str(row["frame_id"])
        if fid in first_line:
            raise InputError(f"{path}:{lineno}: frame_id {fid!r} appears twice (first on line "
                             f"{first_line[fid]}); keep one prediction per frame")
        first_line[fid] = lineno
        if fid not in split_ids:
            other, unknown = (other + 1, unknown) if fid in known else (other, unknown + 1)
            continue
        texts[fid] = row["text"] if isinstance(row["text"], str) else ""
    if not texts:
        raise InputError(f"{path}: no prediction for any of the {len(split_ids)} frames of the "
                         f"{split!r} split ({other} line(s) for frames of other splits, "
                         f"{unknown} for frame ids not in captions.jsonl); score.split picks "
                         "the split to score")
    return Predictions(texts, other, unknown)


NO_INPUT = "no_input"  # parse_status of a frame decode had no sensor data for (decision 0160)


def no_input_frames(path: Path) -> set[str]:
    """Frame ids whose prediction line says `no_input` (decode could not read their radar or
    camera): scored as empty predictions, counted apart from parse failures."""
    return {str(row["frame_id"]) for _, row in read_jsonl(path, ("frame_id",))
            if row.get(NO_INPUT)}


@dataclass(frozen=True)
class Prior:
    """The prior baseline's caption and how it was chosen (decision 0049)."""
    caption: str
    pattern: tuple[str, ...]     # class words in caption (range) order; () if no train objects
    count: int                   # the object count the caption states
    train_frames: int
    pattern_frames: int          # train frames whose caption has exactly this pattern
    train_empty_rate: float      # share of train frames whose caption has no objects

    def as_json(self) -> dict:
        return {"caption": self.caption, "pattern": list(self.pattern), "count": self.count,
                "train_frames": self.train_frames, "pattern_frames": self.pattern_frames,
                "train_empty_rate": self.train_empty_rate}


def prior_caption(captions: list[dict], fmt: str, *, json_count: bool = True) -> Prior:
    """The most frequent non-empty train-split caption pattern (ordered class words, numbers
    abstracted; ties: the lexicographically first), rendered in `fmt` with the per-slot median
    range and azimuth and the median object count of the train frames of that pattern."""
    from statistics import median

    from stages.captioning import render

    train = [c for c in captions if c["split"] == "train"]
    if not train:
        raise InputError("captions.jsonl has no train-split frames: the prior baseline needs "
                         "them")
    empty = sum(not c["objects"] for c in train)
    counts = Counter(tuple(o["class"] for o in c["objects"]) for c in train if c["objects"])
    pattern: tuple[str, ...] = ()
    members = []
    if counts:  # else every train caption is empty: the prior predicts nothing
        pattern = min(counts.items(), key=lambda kv: (-kv[1], kv[0]))[0]
        members = [c for c in train if tuple(o["class"] for o in c["objects"]) == pattern]
    objs = [render.CaptionObject(cls, float(median(c["objects"][j]["range_m"] for c in members)),
                                 float(median(c["objects"][j]["azimuth_deg"] for c in members)))
            for j, cls in enumerate(pattern)]
    # n_objects >= len(pattern) in every member frame, so the count never contradicts the list.
    count = render.half_up(median(c["n_objects"] for c in members)) if members else 0
    text = (render.prose(count, objs) if fmt == "prose"
            else render.json_caption(count, objs, with_count=json_count))
    return Prior(text, pattern, count, len(train), len(members), empty / len(train))


def _parse_all(texts: list[str], fmt: str, top_k: int):
    results = [parsing.parse(t, fmt, top_k) for t in texts]
    objects = [r.objects if r.status != parsing.FAILED else [] for r in results]
    return objects, [r.status == parsing.FAILED for r in results], results


def _gt_objects(frames: list[dict], fmt: str, top_k: int) -> list[list]:
    """Caption-parsed GT: our own captions must parse cleanly, or rendering has a bug."""
    objects, _, results = _parse_all([f[fmt] for f in frames], fmt, top_k)
    for f, r in zip(frames, results):
        if r.status != parsing.OK:
            raise RuntimeError(f"GT caption of {f['frame_id']} does not parse ({r.status}: "
                               f"{'; '.join(r.issues)}): {f[fmt]!r}; custom captions.prose "
                               "templates must stay parseable (docs/captions.md)")
    return objects


def score_texts(frames: list[dict], texts: list[str], fmt: str, top_k: int, prior_text: str,
                cfg: ScoreConfig, missing: list[bool] | None = None,
                no_input: set[str] = frozenset()) -> tuple[dict, list, list, list]:
    """scores.json's metric sections for generated `texts` (one per captions.jsonl row in
    `frames`; `missing[i]`: frame i had no prediction, scored as an empty one), plus the parsed
    GT and predicted objects and the per-frame stats. No I/O: the benchmark times this."""
    import numpy as np

    from stages.captioning import bootstrap, metrics

    weather, seq = [f["weather"] for f in frames], [f["seq"] for f in frames]
    missing = missing or [False] * len(frames)
    gt = _gt_objects(frames, fmt, top_k)
    pred_objs, failed, results = _parse_all(texts, fmt, top_k)
    # A frame without a prediction line (`missing`) or without sensor data (`no_input`) is an
    # empty prediction, not a failed parse; both stay in the denominator.
    absent = [f["frame_id"] in no_input for f in frames]
    for i in (i for i, (m, a) in enumerate(zip(missing, absent)) if m or a):
        pred_objs[i], failed[i] = [], False
    stats = metrics.frame_stats(gt, pred_objs, failed)
    scores = metrics.score_frames(stats, weather, seq)

    prior_objs, prior_failed, _ = _parse_all([prior_text], fmt, top_k)
    prior_stats = metrics.frame_stats(gt, prior_objs * len(frames), prior_failed * len(frames))
    prior = metrics.score_frames(prior_stats, weather, seq)
    scores["baselines"] = {"prior": prior["overall"]}
    scores["baselines_per_weather"] = {"prior": prior["per_weather"]}
    scores["baselines_per_sequence"] = {"prior": prior["per_sequence"]}
    scores["sequence_weather"] = {str(s): w for s, w in zip(seq, weather)}
    scores["sequences_per_weather"] = {w: len(s) for w, s in
                                       bootstrap.sequences_by_weather(weather, seq).items()}
    if cfg.bootstrap:
        # One resampling of [model, prior] serves both CIs and the paired differences.
        both = bootstrap.sequence_replicates(np.concatenate([stats, prior_stats], axis=1),
                                             weather, seq, cfg.bootstrap, cfg.seed)
        width = stats.shape[1]
        scores["ci"] = {"level": cfg.ci_level, **bootstrap.bootstrap_all(
            stats, weather, seq, cfg.bootstrap, cfg.seed, cfg.ci_level,
            replicates=bootstrap.columns(both, slice(0, width)))}
        prior_ci = bootstrap.bootstrap_all(
            prior_stats, weather, seq, cfg.bootstrap, cfg.seed, cfg.ci_level, per_sequence=False,
            replicates=bootstrap.columns(both, slice(width, None)))
        scores["baselines_ci"] = {"prior": {"overall": prior_ci["overall"],
                                            "per_weather": prior_ci["per_weather"]}}
        # F1, and range / azimuth error, model − prior on the same resampled sequences (< 0:
        # the model's error is smaller); the issue-12 question "does it see *where* objects are?"
        paired = bootstrap.paired_differences(stats, prior_stats, weather, seq, cfg.bootstrap,
                                              cfg.seed, cfg.ci_level, PAIRED_METRICS,
                                              replicates=both)
        scores["vs_prior"] = paired.pop("f1")
        scores["vs_prior_mae"] = paired
    scores["format"] = fmt
    status = [MISSING if m else NO_INPUT if a else r.status
              for r, m, a in zip(results, missing, absent)]
    scores["parse_status"] = {s: status.count(s) for s in
                              (parsing.OK, parsing.PARTIAL, parsing.FAILED, MISSING, NO_INPUT)}
    return scores, gt, pred_objs, stats


def run(cfg: ScoreConfig, inputs: Inputs, out: Path, scratch: Path) -> dict:
    from stages.captioning.report import render

    cap_art = inputs["captions"]
    captions = [row for _, row in read_jsonl(cap_art.file("captions.jsonl"), _CAPTION_KEYS)]
    by_id = {c["frame_id"]: c for c in captions}
    decode = inputs.get("decode") if cfg.predictions is None else None
    fmt = cfg.format or (decode.outputs.get("format") if decode else None) \
        or cap_art.outputs.get("format", "json")
    if fmt not in ("prose", "json"):
        raise InputError(f"unknown caption format {fmt!r} (decode/captions manifest)")
    top_k = int(cap_art.outputs.get("top_k", 4))
    if decode is not None and cfg.split not in decode.outputs.get("splits", ["val", "test"]):
        raise InputError(f"decode captioned only {decode.outputs['splits']} (decode.splits), "
                         f"not score.split={cfg.split!r}: add it, e.g. "
                         f"-s 'decode.splits=[val,test]'")
    pred_path = Path(cfg.predictions) if cfg.predictions else decode.file("predictions.jsonl")
    frames = [c for c in captions if c["split"] == cfg.split]  # captions order: deterministic
    if not frames:
        raise InputError(f"{cap_art.file('captions.jsonl')}: no frame of the {cfg.split!r} "
                         "split (score.split)")
    split_ids = {f["frame_id"] for f in frames}
    read = read_predictions(pred_path, split_ids, by_id, cfg.split)
    preds = read.texts
    missing = [f["frame_id"] not in preds for f in frames]
    texts = [preds.get(f["frame_id"], "") for f in frames]
    prior = prior_caption(captions, fmt,
                          json_count=bool(cap_art.outputs.get("json_count", True)))
    scores, gt, pred_objs, stats = score_texts(frames, texts, fmt, top_k, prior.caption, cfg,
                                               missing, no_input_frames(pred_path))
    scores["split"] = cfg.split
    scores["ignored_lines"] = {"other_split": read.other_split, "unknown": read.unknown}
    scores["prior_definition"] = prior.as_json()
    head_stats = None
    if "detect_predict" in inputs:  # the set-prediction head on the same frames (issue 13)
        scores["head"], head_stats = _head(cfg, inputs, captions, frames, texts, fmt, top_k,
                                           cap_art)
    if decode is not None:
        swap = _swap_test(decode, texts, gt, frames, stats, fmt, top_k, cfg)
        if swap:
            scores["swap_test"] = swap
        # decode's schema defaults a norm it did not measure to 0: report only measured ones
        norms = {k: float(decode.outputs[k]) for k in _TOKEN_NORMS
                 if isinstance(decode.outputs.get(k), (int, float)) and decode.outputs[k] > 0}
        if norms:
            scores["token_norms"] = norms

    write_json(out / "scores.json", scores)
    write_frame_stats(out / FRAME_STATS, frames, stats)
    if head_stats is not None:
        write_frame_stats(out / HEAD_FRAME_STATS, frames, head_stats)
    # Named portably (docs/store.md §1.4): the decode artifact by key, a given file by name.
    source = (Path(cfg.predictions).name if cfg.predictions
              else f"decode/{decode.key[:12]}/predictions.jsonl")
    report = render(scores, fmt=fmt, source=source, level=cfg.ci_level)
    if "head" in scores:
        from stages.detection.scoring import report_section

        report += report_section(scores["head"], scores.get("sequences_per_weather"))
    write_text(out / "report.md", report)
    _figures(cfg, inputs, scores, frames, texts, gt, pred_objs, out)
    swap = scores.get("swap_test")
    return {"overall": _without_count(scores["overall"]),
            "prior": _without_count(scores["baselines"]["prior"]),
            "format": fmt, "split": cfg.split, "n_frames": len(frames),
            "parse_status": scores["parse_status"], "ignored_lines": scores["ignored_lines"],
            "prior_caption": prior.caption, "train_empty_rate": prior.train_empty_rate,
            "swap_changed_fraction": None if swap is None else
            {kind: swap[f"changed_fraction_{kind}"] for kind in ("zeros", "noise")},
            "swap_verdict": None if swap is None else swap["verdict"],
            "head": _without_count(scores["head"]["overall"]) if "head" in scores else None}


def _head(cfg, inputs, captions, frames, texts, fmt, top_k, cap_art) -> tuple[dict, object]:
    """scores.json's `head` (caption metrics, paired differences and BEV AP of the head's
    predictions, `detect_predict`) and the head's per-frame stats."""
    from stages.common.frames import read_frames
    from stages.detection.scoring import score_head

    objects = {r["frame_id"]: r.get("objects", []) for r in read_frames(inputs["ingest"])}
    prior_json = prior_caption(captions, "json",
                               json_count=bool(cap_art.outputs.get("json_count", True))).caption
    predicted = inputs["detect_predict"]
    probes = {k: v for k, v in predicted.outputs.get("metrics", {}).items()
              if k.startswith("probe_")}
    return score_head(predicted.path, probes, captions, frames, objects, texts, fmt,
                      prior_json, top_k, cfg.bootstrap, cfg.seed, cfg.ci_level)


FRAME_STATS = "frame_stats.npz"  # per-frame metric counts: paired comparisons across variants
HEAD_FRAME_STATS = "head_frame_stats.npz"  # the same for the head's captions (`pipeline compare`)


def write_frame_stats(path: Path, frames: list[dict], stats) -> None:
    """frame_id, seq, weather and the metrics.STATS counts of every scored frame, so `pipeline
    table` and `pipeline compare` can compare two configurations on the same frames with a
    paired bootstrap."""
    import numpy as np

    from stages.captioning.metrics import STATS

    tmp = path.with_name(f".{path.stem}.tmp.npz")
    np.savez_compressed(tmp, stats=stats, columns=np.array(STATS),
                        frame_id=np.array([f["frame_id"] for f in frames]),
                        seq=np.array([str(f["seq"]) for f in frames]),
                        weather=np.array([f["weather"] for f in frames]))
    tmp.replace(path)


def _without_count(m: dict) -> dict:
    return {k: v for k, v in m.items() if k != "n_frames"}


SWAP_CHANGED_BELOW = 0.05  # fewer changed captions than this: the model ignores the radar
DEPENDS, NOT_INFORMATIVE, IGNORES, NO_CI = ("depends on the radar", "changed but not informative",
                                            "ignores the radar", "no CI")


def swap_verdict(changed_fraction: float, drop_ci: list | None) -> str:
    """One substitute's verdict: IGNORES when under 5 % of captions change; DEPENDS only when
    the paired CI of F1(real) − F1(substitute) lies above 0; NOT_INFORMATIVE otherwise (the
    captions change but the F1 does not reliably drop); NO_CI without a bootstrap."""
    if changed_fraction < SWAP_CHANGED_BELOW:
        return IGNORES
    if not drop_ci or None in drop_ci:
        return NO_CI
    return DEPENDS if drop_ci[0] > 0 else NOT_INFORMATIVE


def combined_swap_verdict(verdicts: list[str]) -> str:
    """The captions depend on the radar only if every substitute says so."""
    for v in (IGNORES, NO_CI, NOT_INFORMATIVE):
        if all(x == v for x in verdicts):
            return v
    return DEPENDS if all(x == DEPENDS for x in verdicts) else NOT_INFORMATIVE


def _swap_test(decode: Artifact, texts: list[str], gt, frames, stats, fmt, top_k,
               cfg: ScoreConfig) -> dict | None:
    """Captions with the radar replaced by zeros / noise: how many change, their F1, and the
    paired sequence-level bootstrap CI of F1(real) − F1(substitute)."""
    from stages.captioning import bootstrap, metrics

    weather, seq = [f["weather"] for f in frames], [f["seq"] for f in frames]
    split_ids = {f["frame_id"] for f in frames}
    out: dict = {}
    verdicts = []
    for kind in ("zeros", "noise"):
        path = decode.file(f"predictions_{kind}.jsonl")
        if not path.is_file():
            return None
        swapped = read_predictions(path, split_ids, split=cfg.split).texts
        lacking = [f["frame_id"] for f in frames if f["frame_id"] not in swapped]
        if lacking:
            raise InputError(f"{path}: no prediction for {len(lacking)} scored frame(s), "
                             f"e.g. {lacking[0]!r}")
        sw = [swapped[f["frame_id"]] for f in frames]
        changed = sum(a.strip() != b.strip() for a, b in zip(sw, texts)) / len(frames)
        objs, failed, _ = _parse_all(sw, fmt, top_k)
        sw_stats = metrics.frame_stats(gt, objs, failed)
        out[f"changed_fraction_{kind}"] = changed
        out[f"f1_{kind}"] = metrics.summarise(sw_stats)["f1"]
        drop = None
        if cfg.bootstrap:
            drop = bootstrap.paired_difference(stats, sw_stats, weather, seq, cfg.bootstrap,
                                               cfg.seed, cfg.ci_level)
            out[f"f1_drop_{kind}"] = drop
        verdicts.append(swap_verdict(changed, drop and drop["ci"]))
        out[f"verdict_{kind}"] = verdicts[-1]
    out["verdict"] = combined_swap_verdict(verdicts)
    return out


def _figures(cfg, inputs, scores, frames, texts, gt, pred_objs, out: Path) -> None:
    from stages.captioning import figures, sectors
    from stages.captioning.heatmap import load_heatmap

    figures.weather_bars(scores["per_weather"], scores["baselines_per_weather"]["prior"],
                         out / "weather.png", ci=scores.get("ci", {}).get("per_weather"))
    cameras = _camera_paths(inputs["ingest"])
    panels = []
    for i in _pick_frames(frames, cfg.qualitative_per_weather):
        f = frames[i]
        heat = load_heatmap(inputs["project"], f["seq"], f["frame_id"])
        pred = [(o.azimuth_deg if o.azimuth_deg is not None else sectors.centre_of(o.sector),
                 o.range_m) for o in pred_objs[i] if o.range_m is not None
                and (o.azimuth_deg is not None or o.sector is not None)]
        panels.append(figures.Panel(
            title=f"{f['weather']} · {f['frame_id']}", camera=cameras.get(f["frame_id"]),
            heatmap=None if heat is None else heat[0],
            range_m=None if heat is None else heat[1],
            azimuth_deg=None if heat is None else heat[2],
            gt=[(o["azimuth_deg"], o["range_m"]) for o in f["objects"]], pred=pred,
            gt_text=_summary(gt[i]), pred_text=_summary(pred_objs[i]), raw_text=texts[i]))
    fov = inputs["captions"].outputs
    figures.qualitative(panels, out / "qualitative.png",
                        fov_deg=float(fov.get("max_abs_azimuth_deg", sectors.FOV_DEG)),
                        max_range_m=float(fov.get("max_range_m", 80.0)))


def _summary(objs) -> str:
    """One line per parsed object: "sedan  13 m  -9° (slightly right)"."""
    from stages.captioning.sectors import NAMES

    lines = []
    for o in objs:
        rng = "?" if o.range_m is None else f"{o.range_m:g} m"
        az = "" if o.azimuth_deg is None else f"{o.azimuth_deg:+g}° "
        sec = "" if o.sector is None else f"({NAMES[o.sector]})"
        lines.append(f"  {o.cls} {rng} {az}{sec}")
    return "\n".join(lines) or "  (no objects)"


def _pick_frames(frames: list[dict], per_weather: int) -> list[int]:
    """Evenly spaced frames of each weather, preferring frames with GT objects."""
    picked = []
    for w in dict.fromkeys(f["weather"] for f in frames):
        idx = [i for i, f in enumerate(frames) if f["weather"] == w]
        with_objects = [i for i in idx if frames[i]["objects"]] or idx
        n = min(per_weather, len(with_objects))
        picked += [with_objects[(2 * j + 1) * len(with_objects) // (2 * n)] for j in range(n)]
    return picked


def _camera_paths(ingest: Artifact) -> dict[str, Path]:
    from stages.common.frames import read_frames

    return {row["frame_id"]: Path(row["files"]["camera"]) for row in read_frames(ingest)
            if row["files"].get("camera")}
