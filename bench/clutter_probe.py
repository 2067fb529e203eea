"""Decision 0027's probe, kept: is the object count linearly readable from the projected map?

For each static-clutter level (dB relative to the nominal wall RCS) this simulates the train and
val sequences at demo geometry (the demo's frames and stride), projects them to 5 channels,
averages channel 0 (compensated power, dB) into 16 x 9 range-azimuth cells and fits a ridge
regression of the number of objects in the caption FOV (|az| <= 53 deg, range <= 80 m) on the
train frames. It reports the val RMSE against predicting the train mean, and a paired bootstrap over val sequences (then frames within them) of each level's
RMSE minus the current level's (scene.CLUTTER_DB as shipped). Val decides: no test
sequence is simulated. The clutter level is a simulator constant (scene.CLUTTER_DB), set here
per level in-process; nothing is written to a pipeline store.

    python bench/clutter_probe.py                      # nominal, -15, -12 dB; 20 train seqs
    python bench/clutter_probe.py --levels=0,-12 --train 12

Last line: JSON {level: {"val_rmse", "mean_rmse", "alpha", "rmse_minus_current": [lo, mid, hi]}}.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from schemas.ingest import DEMO_EXTRA_TRAIN, DEMO_EXTRA_VAL, PAPER_TRAIN, PAPER_VAL  # noqa: E402
from stages.kradar import scene, simulator  # noqa: E402
from stages.kradar.geometry import geometry as get_geometry  # noqa: E402
from stages.kradar.matfile import read_arrdrea  # noqa: E402
from stages.kradar.projection import project  # noqa: E402

CELLS = (16, 9)   # range x azimuth cells of the coarse map
ALPHAS = (0.1, 1.0, 10.0, 100.0, 1000.0)


def fov_count(objects: list[dict]) -> int:
    return sum(1 for o in objects
               if math.hypot(o["x"], o["y"]) <= 80.0
               and abs(math.degrees(math.atan2(o["y"], o["x"]))) <= 53.0)


def coarse(power_db: np.ndarray) -> np.ndarray:
    """(R, A) -> CELLS means; trailing bins that do not fill a cell are dropped."""
    r, a = power_db.shape
    cr, ca = r // CELLS[0], a // CELLS[1]
    p = power_db[:cr * CELLS[0], :ca * CELLS[1]]
    return p.reshape(CELLS[0], cr, CELLS[1], ca).mean(axis=(1, 3)).ravel()


def features(root: Path, seqs: list[int], geo_name: str, frames: int, stride: int, seed: int):
    geo = get_geometry(geo_name)
    xs, ys, gs = [], [], []
    for seq in seqs:
        path = root / str(seq)
        simulator.simulate_sequence(path, geo_name, seq, frames, seed, frame_stride=stride)
        truth = [json.loads(line) for line in (path / simulator.TRUTH_FILE).read_text().splitlines()]
        for t in truth:
            idx = t["frame_id"].split("/")[1]
            max_el = read_arrdrea(path / "radar_tesseract" / f"tesseract_{idx}.mat",
                                  reduce="max_elevation", expected_shape=geo.shape)
            xs.append(coarse(project(max_el, geo, 5)[0]))
            ys.append(fov_count(t["objects"]))
            gs.append(seq)
    return np.asarray(xs, np.float64), np.asarray(ys, np.float64), np.asarray(gs)


def ridge(x: np.ndarray, y: np.ndarray, alpha: float):
    mu, sd = x.mean(0), x.std(0) + 1e-9
    z = (x - mu) / sd
    w = np.linalg.solve(z.T @ z + alpha * np.eye(z.shape[1]), z.T @ (y - y.mean()))
    return lambda q: ((q - mu) / sd) @ w + y.mean()


def rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def paired_rmse_ci(sq_a: np.ndarray, sq_b: np.ndarray, groups: np.ndarray, n: int = 2000,
                   seed: int = 0) -> list[float]:
    """95 % CI of RMSE(a) - RMSE(b) on the same frames: resample sequences, then frames."""
    rng = np.random.default_rng(seed)
    seqs = np.unique(groups)
    members = [np.flatnonzero(groups == s) for s in seqs]
    diffs = []
    for _ in range(n):
        idx = np.concatenate([rng.choice(m, len(m)) for m in
                              (members[i] for i in rng.integers(0, len(seqs), len(seqs)))])
        diffs.append(np.sqrt(sq_a[idx].mean()) - np.sqrt(sq_b[idx].mean()))
    lo, mid, hi = np.percentile(diffs, [2.5, 50, 97.5])
    return [round(float(lo), 3), round(float(mid), 3), round(float(hi), 3)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--levels", default="0,-15,-12", help="clutter dB levels (0 = nominal)")
    ap.add_argument("--train", type=int, default=20,
                    help="train sequences: the paper's 12, then demo extras")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--stride", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    train = (PAPER_TRAIN + DEMO_EXTRA_TRAIN)[:args.train]
    val = PAPER_VAL + DEMO_EXTRA_VAL
    out, sq, current = {}, {}, scene.CLUTTER_DB
    for level in (float(v) for v in args.levels.split(",")):
        t0 = time.perf_counter()
        scene.CLUTTER_DB = level
        with tempfile.TemporaryDirectory(prefix="clutter-probe-") as tmp:
            xtr, ytr, _ = features(Path(tmp) / "train", train, "demo", args.frames, args.stride,
                                args.seed)
            xva, yva, gva = features(Path(tmp) / "val", val, "demo", args.frames, args.stride,
                                args.seed)
        # alpha chosen by leave-sequences-out inside train (train-only choice), scored on val.
        groups = np.repeat(np.arange(len(train)), len(ytr) // len(train))
        folds = np.array_split(np.arange(len(train)), 4)

        def cv(alpha: float) -> float:
            errs = []
            for f in folds:
                held = np.isin(groups, f)
                pred = ridge(xtr[~held], ytr[~held], alpha)(xtr[held])
                errs.append(rmse(pred, ytr[held]))
            return float(np.mean(errs))
        alpha = min(ALPHAS, key=cv)
        pred = ridge(xtr, ytr, alpha)(xva)
        sq[level] = (pred - yva) ** 2
        sq["mean"] = (ytr.mean() - yva) ** 2
        out[f"{level:g}"] = {"val_rmse": round(rmse(pred, yva), 3),
                            "mean_rmse": round(rmse(np.full_like(yva, ytr.mean()), yva), 3),
                            "alpha": alpha, "train_cv_rmse": round(cv(alpha), 3),
                            "n_train": len(ytr), "n_val": len(yva),
                            "seconds": round(time.perf_counter() - t0, 1)}
        print(f"clutter {level:+g} dB: {out[f'{level:g}']}", file=sys.stderr, flush=True)
    if current in sq:
        for level in (k for k in sq if k != "mean"):
            out[f"{level:g}"]["rmse_minus_current"] = paired_rmse_ci(sq[level], sq[current], gva)
            out[f"{level:g}"]["rmse_minus_mean"] = paired_rmse_ci(sq[level], sq["mean"], gva)
    out["current_db"] = current
    print(json.dumps(out))


if __name__ == "__main__":
    main()
