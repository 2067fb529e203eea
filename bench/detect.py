"""The detection head's val figures and wall time for a few configurations (decision 0190).

Runs `stages.detect.run` (training) and `stages.detect_predict.run` on the ingest / project /
align artifacts a store's refs point to (after `pipeline run --until align`), once per
configuration, and prints one JSON line each:
seconds, val loss, val caption F1, range and azimuth MAE on matched objects, val BEV AP. Only the
val split decides; the test split is never looked at here.

Usage: python bench/detect.py --store DIR [-s features=map -s epochs=20 ...] [--grid NAME]
       python bench/detect.py --synthetic [--stride 8]   # timing only, no store needed
  --grid features   map / tokens / pyramid at the demo defaults
  --grid epochs     4 / 8 / 16 epochs      (also: lr, width, layers, finetune)

--synthetic builds hand-made frames at the demo's sizes (2,400 train, 1,200 val, 1,200 test
frames of 5 x 64 x 27; tests/stages/detection/detect_fixture.py) over a fresh encoder of the given
output stride: its quality figures mean nothing, its wall time is the stage's at demo scale.

Each line also gives the training speed (steps/s, mean over the evaluated epochs) and the wall
seconds of both stages (features, training, prediction, threshold choice, val AP;
`predict_seconds`: detect_predict's part).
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
    args = ap.parse_args()
    base = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.s)}
    if args.synthetic:
        data = tempfile.TemporaryDirectory()
        arts = synthetic(Path(data.name), args.stride)
    elif args.store is None:
        ap.error("--store DIR (a store after `pipeline run --until align`) or --synthetic")
    else:
        arts = artifacts(args.store, args.align)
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
            pred = detect_predict.run(DetectPredictConfig(), {**arts, "detect": head}, pout,
                                      scratch, captions=CaptionsConfig())
            seconds, predict_s = time.perf_counter() - t0, time.perf_counter() - t1
            res["metrics"].update(pred["metrics"])
            history = json.loads((scratch / "checkpoint.json").read_text())["history"]
        speeds = [h["steps_per_s"] for h in history if "steps_per_s" in h]
        row = {"config": {**base, **extra}, "synthetic": args.synthetic,
               "seconds": round(seconds, 1), "predict_seconds": round(predict_s, 1),
               "steps": res["steps"],
               "steps_per_s": round(sum(speeds) / len(speeds), 2) if speeds else None,
               "val_losses": [round(v, 3) for v in res["val_losses"]],
               "best_epoch": res["best_epoch"], "threshold": pred["score_threshold"],
               **{k: (round(v, 4) if isinstance(v, float) else v)
                  for k, v in res["metrics"].items() if k.startswith("val_")}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
