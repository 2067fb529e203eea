"""The detection head's val figures and wall time for a few configurations (decision 0190).

Runs `stages.detect.run` (training) and `stages.detect_predict.run` on the ingest / project /
align artifacts a store's refs point to (after `pipeline run --until align`), once per
configuration, and prints one JSON line each:
seconds, val loss, val caption F1, range and azimuth MAE on matched objects, val BEV AP. Only the
val split decides; the test split is never looked at here.

Usage: python bench/detect.py --store DIR [-s features=map -s epochs=20 ...] [--grid NAME]
       python bench/detect.py --store DIR --val-also 47,107   # a larger val, see below
       python bench/detect.py --store DIR --hold-out-weather rain   # a fold, see below
       python bench/detect.py --synthetic [--stride 8]   # timing only, no store needed
  --grid features   map / tokens / pyramid at the demo defaults
  --grid epochs     4 / 8 / 16 epochs      (also: lr, width, layers, finetune)

--synthetic builds hand-made frames at the demo's sizes (2,400 train, 1,200 val, 1,200 test
frames of 5 x 64 x 27; tests/stages/detection/detect_fixture.py) over a fresh encoder of the given
output stride: its quality figures mean nothing, its wall time is the stage's at demo scale.

`--val-also SEQ,...` moves those train sequences to val for the head (training, epoch and
threshold choice, and every val figure here): val has one sequence of most weathers (three of
heavy snow since decision 0222), too few to compare head options on one weather. The Stage-1
encoder was aligned on those sequences, so their figures are optimistic; they serve to compare
head options, not to report. `--hold-out-weather W` moves every train sequence of weather W:
a fold whose val holds a weather the head never trained on, as test holds fog and light snow
(val, by the protocol, holds neither). Its `val_per_weather[W]` is the unseen weather's figure
(decision 0225: rain, eight train sequences, stands in for light snow).

Each line also gives the training speed (steps/s, mean over the evaluated epochs) and the wall
seconds of both stages (features, training, prediction, threshold choice, val AP;
`predict_seconds`: detect_predict's part).

Each line also breaks the val matched-object errors down (`val_pairs`): the class-gated pairs
of the caption metric (`stages.captioning.metrics.frame_stats`: Hungarian on range within each
(frame, class), no distance gate) split into *near* pairs (|Δrange| <= --near-m and
|Δazimuth| <= --near-deg: the same object, a true positive in the nuScenes sense) and *gross*
ones (a missed or spurious object paired with another of its class), with the share and the
MAE of each, the share of the total error the gross ones carry, and
`val_gt_detected` (the share of GT caption objects that some detection above the threshold
places within the near gate, in the caption or beyond its top-k) and `val_duplicates` (the
share of caption objects with a same-class caption object within 3 m), and `val_per_weather`
the F1, MAEs and near share of each val weather (one sequence for most: read with care). `val_sweep` gives
F1 / near F1 / MAEs / near share at every confidence threshold of detect_predict's grid, from the same
boxes.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

GRIDS = {"features": [{"features": f} for f in ("map", "tokens", "pyramid")],
         "epochs": [{"epochs": e} for e in (4, 8, 16)],
         "lr": [{"lr": v} for v in (5e-4, 1e-3, 2e-3)],
         "width": [{"d_model": d, "ffn": 2 * d} for d in (64, 128)],
         "layers": [{"layers": n} for n in (2, 3)],
         "finetune": [{"finetune_encoder": False}, {"finetune_encoder": True, "epochs": 6}]}


def artifacts(store_dir: Path, align_dir: Path | None = None) -> dict:
    """The store's latest ingest / project / align (or an align output directory)."""
    from artifacts.store import Store
    from artifacts.view import Artifact

    store = Store(store_dir)
    out = {}
    for stage in ("ingest", "project") + (() if align_dir else ("align",)):
        ref = json.loads((store_dir / "refs" / f"{stage}.json").read_text())
        out[stage] = store.load(stage, ref["key"])
    if align_dir:
        conf = json.loads((align_dir / "config.json").read_text())
        out["align"] = Artifact("align", "0" * 64, align_dir,
                                {"outputs": {"metrics": conf.get("metrics", {})}})
    return out


def synthetic(root: Path, stride: int) -> dict:
    """Demo-sized hand-made ingest / project / align artifacts (timing only)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "stages" / "detection"))
    import detect_fixture as fx

    from stages.nn.align_head import AlignHead
    from stages.nn.projector import Projector
    from stages.nn.radar_encoder import RadarEncoder
    from stages.training.checkpoint import save_align

    fx.SEQS = {"1": ("train", "normal"), "2": ("train", "rain"), "3": ("val", "normal"),
               "4": ("test", "fog")}
    arts = fx.build_detect_fixture(root, frames_per_seq=1200, shape=(5, 64, 27),
                                   range_bin_m=1.25, chunk=8)
    conf = json.loads((root / "align" / "config.json").read_text())
    conf["encoder"]["output_stride"] = stride
    save_align(root / "align", RadarEncoder(5, grid=(2, 2), output_stride=stride),
               Projector(512, 16, "layernorm"), AlignHead(16, 8), conf)
    return arts


def _near(objs_a: list, objs_b: list, near_m: float, near_deg: float) -> list[bool]:
    """For each object of `objs_a`: is a same-class object of `objs_b` within the gate?"""
    return [any(b.cls == a.cls and abs(b.range_m - a.range_m) <= near_m
                and abs(b.azimuth_deg - a.azimuth_deg) <= near_deg for b in objs_b)
            for a in objs_a]


def breakdown(gt: list, pred: list, near_m: float, near_deg: float) -> dict:
    """Near / gross split of the caption metric's matched pairs (module docstring)."""
    import numpy as np

    from stages.captioning.metrics import matched_pairs

    pairs = matched_pairs(gt, pred)
    dr, da = pairs["range_err"], pairs["azimuth_err"]
    ok = np.isfinite(dr) & np.isfinite(da)
    dr, da = dr[ok], da[ok]
    near = (dr <= near_m) & (da <= near_deg)

    def mae(x, sel):
        return round(float(x[sel].mean()), 3) if sel.any() else None

    def share(x, sel):
        return round(float(x[sel].sum() / x.sum()), 3) if x.sum() > 0 else None

    return {"n": int(len(dr)), "near_share": round(float(near.mean()), 3) if len(dr) else None,
            "range_mae": mae(dr, np.ones_like(near)), "azimuth_mae": mae(da, np.ones_like(near)),
            "near_range_mae": mae(dr, near), "near_azimuth_mae": mae(da, near),
            "gross_range_mae": mae(dr, ~near), "gross_azimuth_mae": mae(da, ~near),
            "gross_share_of_range_error": share(dr, ~near),
            "gross_share_of_azimuth_error": share(da, ~near)}


def val_diagnostic(ingest, pout: Path, threshold: float, captions, near_m: float,
                   near_deg: float, threshold_by: str,
                   class_thresholds: dict | None = None) -> dict:
    """The val error breakdown and threshold sweep of one detect_predict output `pout` (the
    breakdown at its thresholds, shared and per class; the sweeps with one shared threshold)."""
    import math

    from stages.captioning import parse
    from stages.captioning.vocab import class_word
    from stages.common.frames import read_frames
    from stages.common.jsonl import read_jsonl
    from stages.detection.rule import (THRESHOLDS, caption_scores, choose_threshold,
                                       gt_objects as _gt_objects, written)
    from stages.detection.head import caption_text, suppress
    from stages.detection.metrics import evaluate

    texts = {r["frame_id"]: r for _, r in read_jsonl(pout / "predictions.jsonl")
             if r["split"] == "val" and not r.get("no_input")}
    boxes = {r["frame_id"]: r["boxes"] for _, r in read_jsonl(pout / "boxes.jsonl")
             if r["frame_id"] in texts}
    frames = [f for f in read_frames(ingest) if f["frame_id"] in texts]
    dets = [boxes[f["frame_id"]] for f in frames]
    gt = _gt_objects(frames, captions)

    def objects(t):
        return [parse.parse(caption_text(d, t, captions), "json", captions.top_k).objects
                for d in dets]

    kept = [written(d, threshold, class_thresholds) for d in dets]
    pred = [parse.parse(caption_text(d, 0.0, captions), "json", captions.top_k).objects
            for d in kept]
    if [caption_text(d, 0.0, captions) for d in kept] != \
            [texts[f["frame_id"]]["text"] for f in frames]:
        raise AssertionError("the boxes at the chosen thresholds do not give detect_predict's "
                             "captions (min_box_score above a threshold?)")
    out = breakdown(gt, pred, near_m, near_deg)
    summary = caption_scores(frames, dets, threshold, captions, gt, class_thresholds)
    for key in ("range_mae", "azimuth_mae"):     # the same pairs as the caption metric
        if out[key] is not None and not math.isclose(out[key], summary[key], abs_tol=2e-3):
            raise AssertionError(f"pair breakdown {key} {out[key]} != caption metric "
                                 f"{summary[key]}")
    # every detection above the threshold in the captions' FOV, not only the top-k
    fov = [[parse.ParsedObject(class_word(d["class"]), d["range_m"], d["azimuth_deg"])
            for d in ds if d["range_m"] <= captions.max_range_m
            and abs(d["azimuth_deg"]) <= captions.max_abs_azimuth_deg] for ds in kept]
    found = [x for g, f in zip(gt, fov) for x in _near(g, f, near_m, near_deg)]

    def xy(o):
        a = math.radians(o.azimuth_deg)
        return o.range_m * math.cos(a), o.range_m * math.sin(a)

    dup = [any(j != i and b.cls == a.cls and math.dist(xy(a), xy(b)) <= 3.0
               for j, b in enumerate(p)) for p in pred for i, a in enumerate(p)]
    sweep = []
    for t in THRESHOLDS:
        p = objects(t)
        m = caption_scores(frames, dets, t, captions, gt)
        b = breakdown(gt, p, near_m, near_deg)
        sweep.append({"t": t, "f1": round(m["f1"] or 0, 4),
                      "near_f1": round(m["near_f1"], 4), "range_mae": b["range_mae"],
                      "azimuth_mae": b["azimuth_mae"], "near_share": b["near_share"],
                      "pairs": b["n"]})
    nms = []
    for radius in (0.0, 1.5, 2.0, 3.0, 4.0):   # 0: none (AP from boxes.jsonl, score >= min_box)
        sup = [suppress(d, radius) if radius else d for d in dets]
        t, m = choose_threshold(frames, sup, captions, threshold_by)
        b = breakdown(gt, [parse.parse(caption_text(d, t, captions), "json",
                                       captions.top_k).objects for d in sup],
                      near_m, near_deg)
        nms.append({"radius_m": radius, "t": t, "f1": round(m["f1"] or 0, 4),
                    "range_mae": b["range_mae"], "azimuth_mae": b["azimuth_mae"],
                    "near_share": b["near_share"],
                    "ap": evaluate([f["objects"] for f in frames], sup,
                                   [f["weather"] for f in frames],
                                   [f["seq"] for f in frames])["overall"]["mean@0.3"]})
    per_weather = {}
    for w in sorted({f["weather"] for f in frames}):
        sel = [i for i, f in enumerate(frames) if f["weather"] == w]
        m = caption_scores([frames[i] for i in sel], [dets[i] for i in sel], threshold,
                           captions, [gt[i] for i in sel], class_thresholds)
        b = breakdown([gt[i] for i in sel], [pred[i] for i in sel], near_m, near_deg)
        per_weather[w] = {"sequences": len({frames[i]["seq"] for i in sel}),
                          "f1": round(m["f1"] or 0, 4), "near_f1": round(m["near_f1"], 4),
                          "range_mae": b["range_mae"],
                          "azimuth_mae": b["azimuth_mae"], "near_share": b["near_share"],
                          "pairs": b["n"]}
    from range_error import near_truck_fates, near_truck_offsets

    near_trucks = {"fates": dict(near_truck_fates(gt, pred, 25.0, near_m, near_deg)),
                   "nearest_written": near_truck_offsets(gt, pred, 25.0),
                   "fates_per_weather": {
                       w: dict(near_truck_fates([g for g, f in zip(gt, frames) if f["weather"] == w],
                                                [p for p, f in zip(pred, frames) if f["weather"] == w],
                                                25.0, near_m, near_deg))
                       for w in sorted({f["weather"] for f in frames})}}
    return {"val_pairs": out, "near_gate": [near_m, near_deg], "val_nms": nms,
            "val_near_trucks": near_trucks,
            "val_per_weather": per_weather,
            "val_gt_detected": round(sum(found) / max(1, len(found)), 3),
            "val_duplicates": round(sum(dup) / max(1, len(dup)), 3), "val_sweep": sweep}


def held_out(ingest, weather: str) -> set[int]:
    """The train sequences of `weather` (`--hold-out-weather`); an error names the weathers
    train holds when it has none of this one."""
    from stages.common.frames import read_frames

    by_weather: dict[str, set[int]] = {}
    for rec in read_frames(ingest):
        if rec["split"] == "train":
            by_weather.setdefault(rec["weather"], set()).add(rec["seq"])
    if weather not in by_weather:
        raise SystemExit(f"--hold-out-weather {weather}: no train sequence of it; train holds "
                         f"{', '.join(sorted(by_weather))}")
    print(f"detect bench: {weather} held out: train sequences "
          f"{','.join(map(str, sorted(by_weather[weather])))} are val", file=sys.stderr)
    return by_weather[weather]


def move_to_val(seqs: set[int]) -> None:
    """Relabel the train frames of `seqs` as val wherever the head's stages and this bench
    read the frame index (`--val-also`)."""
    from stages import detect, detect_predict
    from stages.common import frames

    read = frames.read_frames

    def relabelled(ingest, parts=None):
        out = read(ingest, parts)
        for rec in out:
            if rec["split"] == "train" and rec["seq"] in seqs:
                rec["split"] = "val"
        return out

    frames.read_frames = detect.read_frames = detect_predict.read_frames = relabelled


def main() -> None:
    import yaml

    from schemas.captions import CaptionsConfig
    from artifacts.view import Artifact
    from schemas.detect import DetectConfig
    from schemas.detect_predict import DetectPredictConfig
    from stages import detect, detect_predict

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, default=None)
    ap.add_argument("--synthetic", action="store_true", help="demo-sized hand-made frames")
    ap.add_argument("--stride", type=int, default=8, help="encoder output stride (--synthetic)")
    ap.add_argument("-s", action="append", default=[], help="detect.KEY=VALUE for every run")
    ap.add_argument("--grid", choices=sorted(GRIDS), default=None)
    ap.add_argument("--align", type=Path, default=None, help="an align output dir instead")
    ap.add_argument("-p", action="append", default=[],
                    help="detect_predict.KEY=VALUE for every run")
    from stages.captioning.metrics import NEAR_AZIMUTH_DEG, NEAR_RANGE_M

    ap.add_argument("--near-m", type=float, default=NEAR_RANGE_M, help="near-pair gate, range (m)")
    ap.add_argument("--near-deg", type=float, default=NEAR_AZIMUTH_DEG,
                    help="near-pair gate, azimuth (deg)")
    ap.add_argument("--val-also", default="",
                    help="comma-separated train sequences the head treats as val")
    ap.add_argument("--hold-out-weather", default=None, metavar="WEATHER",
                    help="every train sequence of this weather is val for the head (a fold "
                         "whose val holds a weather the head never trained on)")
    args = ap.parse_args()
    if args.hold_out_weather and args.store is None:
        ap.error("--hold-out-weather needs --store (the weathers are the store's)")
    base = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.s)}
    pbase = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.p)}
    if args.synthetic:
        data = tempfile.TemporaryDirectory()
        arts = synthetic(Path(data.name), args.stride)
    elif args.store is None:
        ap.error("--store DIR (a store after `pipeline run --until align`) or --synthetic")
    else:
        arts = artifacts(args.store, args.align)
    moved = {int(x) for x in args.val_also.split(",") if x}
    if args.hold_out_weather:
        moved |= held_out(arts["ingest"], args.hold_out_weather)
    if moved:
        move_to_val(moved)
    rows = []
    for extra in GRIDS[args.grid] if args.grid else [{}]:
        cfg = DetectConfig(**{**base, **extra})
        with tempfile.TemporaryDirectory() as tmp:
            out, scratch, pout = Path(tmp, "out"), Path(tmp, "scratch"), Path(tmp, "pred")
            for d in (out, scratch, pout):
                d.mkdir()
            t0 = time.perf_counter()
            res = detect.run(cfg, arts, out, scratch, captions=CaptionsConfig())
            t1 = time.perf_counter()
            head = Artifact("detect", "0" * 64, out, {"outputs": res})
            pred = detect_predict.run(DetectPredictConfig(**pbase), {**arts, "detect": head},
                                      pout, scratch, captions=CaptionsConfig())
            seconds, predict_s = time.perf_counter() - t0, time.perf_counter() - t1
            res["metrics"].update(pred["metrics"])
            history = json.loads((scratch / "checkpoint.json").read_text())["history"]
            diag = val_diagnostic(arts["ingest"], pout, pred["score_threshold"],
                                  CaptionsConfig(), args.near_m, args.near_deg,
                                  DetectPredictConfig(**pbase).threshold_by,
                                  pred["class_thresholds"])
        speeds = [h["steps_per_s"] for h in history if "steps_per_s" in h]
        row = {"config": {**base, **extra}, "predict": pbase, "synthetic": args.synthetic,
               "seconds": round(seconds, 1), "predict_seconds": round(predict_s, 1),
               "steps": res["steps"],
               "steps_per_s": round(sum(speeds) / len(speeds), 2) if speeds else None,
               "val_losses": [round(v, 3) for v in res["val_losses"]],
               "best_epoch": res["best_epoch"], "threshold": pred["score_threshold"],
               "truck_logit_threshold": pred.get("truck_logit_threshold"),
               **{k: (round(v, 4) if isinstance(v, float) else v)
                  for k, v in res["metrics"].items() if k.startswith("val_")},
               **diag}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
