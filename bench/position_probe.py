"""Diagnostic (issue 12): do the features the captioner reads say *where* the nearest object is?

Every captioner writes azimuth 0° (decisions 0214, 0217). Either the Stage-1 radar tokens hold no
azimuth, or the frozen LM does not read the azimuth they hold. A ridge probe tells the two apart:
for each val frame with at least one GT caption object, it predicts the first caption object's
(the nearest in the field of view) azimuth and range from frozen features, fitted on train
(λ by leave-sequences-out cross-validation on train, as `align`'s probes;
stages/training/probes.py). Feature sets:

* `radar_tokens`: the 16 pooled Stage-1 radar tokens, concatenated (what the projector and the
  LM receive);
* `radar_mean`: their mean (the one vector Stage 1's count/truck probes read);
* `teacher_tokens`: the camera teacher's 16 pooled patch tokens, concatenated (Stage 1's target);
* `radar_frame`: the standardised radar power map itself, 64 × 27 bins (what the input holds).

Each gets its val MAE next to the train median's (a constant guess, as a caption that always
writes the same number). The probe is linear, and where an object is is not a linear function of
a map: the frame's own probe is far from the detection head's 2° (decision 0229). So a low MAE
says the position is linearly readable; a high one does not prove it absent. Nothing here is a
choice: val is only read. Demo default, AMD EPYC host: about 2 min.

    python bench/position_probe.py --store STORE [-s KEY=VALUE ...]

(`-s` as `pipeline status` takes them, to pick the align/teacher artifacts of a variant.)
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

LAMBDAS = tuple(10.0 ** k for k in range(-1, 7))


def dual_ridge(x_train, y_train, x_val, groups):
    """Ridge on standardised features in its dual form (frames < dims: an n × n solve),
    λ by leave-sequences-out CV on train (4 folds of sequences). Returns (val predictions, λ)."""
    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    xt, xv = (x_train - mu) / sd, (x_val - mu) / sd

    def fit_predict(xa, ya, xb, lam):
        ym = ya.mean()
        k = xa @ xa.T
        alpha = np.linalg.solve(k + lam * np.eye(len(k)), ya - ym)
        return (xb @ xa.T) @ alpha + ym

    uniq = sorted(set(groups))
    folds = [uniq[i::4] for i in range(4)]
    best, best_err = LAMBDAS[-1], math.inf
    for lam in LAMBDAS:
        err = 0.0
        for fold in folds:
            held = np.isin(groups, fold)
            err += float(np.abs(fit_predict(xt[~held], y_train[~held], xt[held], lam)
                                - y_train[held]).sum())
        if err < best_err:
            best, best_err = lam, err
    return fit_predict(xt, y_train, xv, best), best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("-s", action="append", default=[], help="KEY=VALUE, as pipeline status")
    args = ap.parse_args()

    import torch
    import zarr

    from artifacts.store import Store
    from schemas.captions import CaptionsConfig
    from stages.captioning import render
    from stages.common.frames import read_frames
    from stages.detection.head import radar_set, radar_stats
    from stages.training.checkpoint import load_align

    status = subprocess.run(["pipeline", "status", "--store", str(args.store), "--json",
                             *sum((["-s", s] for s in args.s), [])],
                            capture_output=True, text=True, check=True)
    keys = {s["name"]: s["key"] for s in json.loads(status.stdout)["stages"]}
    store = Store(args.store)
    art = {n: store.load(n, keys[n]) for n in ("ingest", "project", "align", "teacher")}
    cap = CaptionsConfig()
    frames = {}
    for r in read_frames(art["ingest"]):
        if r["split"] in ("train", "val"):
            _, objs = render.select(r["objects"], top_k=cap.top_k, max_range_m=cap.max_range_m,
                                    max_abs_azimuth_deg=cap.max_abs_azimuth_deg)
            if objs:
                frames[r["frame_id"]] = (r["split"], r["seq"], objs[0].azimuth_deg,
                                         objs[0].range_m)
    teacher = {}
    for part in sorted(art["teacher"].path.glob("parts/*/teacher.zarr")):
        g = zarr.open_group(str(part), mode="r")
        for fid, tok in zip(g["frame_id"][:], g["tokens"][:]):
            if str(fid) in frames:
                teacher[str(fid)] = np.asarray(tok, np.float64).ravel()
    ids = {s: sorted(f for f, v in frames.items() if v[0] == s and f in teacher)
           for s in ("train", "val")}
    torch.set_num_threads(2)
    encoder, _, _ = load_align(art["align"].path)
    stats = radar_stats(art["align"].path)
    feats = {}
    for split, fids in ids.items():
        radar = radar_set(art["project"].path, fids, stats)
        tokens, power = [], []
        with torch.no_grad():
            for lo in range(0, len(fids), 64):
                x = torch.stack([radar[i] for i in range(lo, min(lo + 64, len(fids)))])
                tokens.append(encoder(x).double().numpy())
                power.append(x[:, 0].reshape(len(x), -1).double().numpy())
        tokens = np.concatenate(tokens)
        feats[split] = {"radar_tokens": tokens.reshape(len(tokens), -1),
                        "radar_mean": tokens.mean(1),
                        "teacher_tokens": np.stack([teacher[f] for f in fids]),
                        "radar_frame": np.concatenate(power)}
    groups = np.array([frames[f][1] for f in ids["train"]])
    result = {"n_train": len(ids["train"]), "n_val": len(ids["val"])}
    for j, target in ((2, "azimuth_deg"), (3, "range_m")):
        y_train = np.array([frames[f][j] for f in ids["train"]])
        y_val = np.array([frames[f][j] for f in ids["val"]])
        median = float(np.abs(np.median(y_train) - y_val).mean())
        row = {"train_median": round(median, 2)}
        for name in feats["train"]:
            pred, lam = dual_ridge(feats["train"][name], y_train, feats["val"][name], groups)
            row[name] = round(float(np.abs(pred - y_val).mean()), 2)
            row[f"{name}_lambda"] = lam
        result[target] = row
        print(f"{target}: val MAE of the nearest caption object's {target} — " + ", ".join(
            f"{k} {v}" for k, v in row.items() if not k.endswith("_lambda")), file=sys.stderr)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
