"""Linear probes and diagnostics of learned features (`align`'s Stage-1 report; the teacher
diagnostic `bench/probe_teacher.py`): what a ridge regression on frozen features reads of the
scene, next to the trivial baselines, and the token-norm report.

Labels per frame: the number of objects in the captions' field of view and whether a bus or
truck is among them. The probe fits on the train split with λ chosen by leave-sequences-out
cross-validation on train only, and is scored on val.
"""
from __future__ import annotations

import math
from pathlib import Path

from stages.common.frames import BUS_OR_TRUCK, fov_objects

LAMBDAS = (1e-1, 1.0, 10.0, 1e2, 1e3, 1e4, 1e5)


def probe_labels(rec: dict, max_range_m: float, max_abs_azimuth_deg: float) -> list[float]:
    """[objects in the field of view, bus/truck present (0/1)] for one frame."""
    objs = fov_objects(rec, max_range_m, max_abs_azimuth_deg)
    return [float(len(objs)), float(any(o["class"] == BUS_OR_TRUCK for o in objs))]


def ridge_probe(x_train, y_train, x_val, groups, lambdas=LAMBDAS):
    """Closed-form ridge regression on standardised features; λ chosen by leave-sequences-out
    cross-validation on the train split only (neighbouring frames of one sequence are nearly
    duplicates, so random folds would favour over-fitting). Returns predictions for `x_val`."""
    import numpy as np

    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    xt, xv = (x_train - mu) / sd, (x_val - mu) / sd

    def fit(x, y, lam):
        ym = y.mean()
        w = np.linalg.solve(x.T @ x + lam * np.eye(x.shape[1]), x.T @ (y - ym))
        return w, ym

    uniq = sorted(set(groups))
    folds = [uniq[i::4] for i in range(min(4, len(uniq)))]
    best, best_err = lambdas[-1], math.inf
    for lam in lambdas if len(folds) > 1 else ():
        err = 0.0
        for fold in folds:
            held = np.isin(groups, fold)
            w, ym = fit(xt[~held], y_train[~held], lam)
            err += float(((xt[held] @ w + ym - y_train[held]) ** 2).sum())
        if err < best_err:
            best, best_err = lam, err
    w, ym = fit(xt, y_train, best)
    return xv @ w + ym


def probe_metrics(f_train, y_train, f_val, y_val, groups) -> dict[str, float]:
    """Count RMSE and bus/truck accuracy of ridge probes (train → val) on features `f_*`
    (frames × dims), each with its trivial baseline (predict the train mean / the majority).
    `y_*`: frames × [count, bus/truck] (`probe_labels`); `groups`: the train frames' sequences."""
    import numpy as np

    y_train, y_val = np.asarray(y_train, float), np.asarray(y_val, float)
    groups = np.asarray(groups)
    count_pred = ridge_probe(f_train, y_train[:, 0], f_val, groups)
    bt_pred = ridge_probe(f_train, y_train[:, 1], f_val, groups) >= 0.5
    majority = float(y_train[:, 1].mean() >= 0.5)
    rmse = lambda p: float(np.sqrt(np.mean((p - y_val[:, 0]) ** 2)))  # noqa: E731
    return {
        "probe_count_rmse": rmse(count_pred),
        "probe_count_rmse_mean_baseline": rmse(np.full(len(y_val), y_train[:, 0].mean())),
        "probe_bus_truck_acc": float(np.mean(bt_pred == (y_val[:, 1] >= 0.5))),
        "probe_bus_truck_acc_majority_baseline": float(np.mean(majority == y_val[:, 1])),
    }


def pooled_features(encoder, projector, dataset, batch_size: int):
    """(frames × 512 mean-pooled encoder tokens as float64 numpy, the mean L2 norm of the
    projected tokens) over a dataset of (radar, target) pairs, in eval mode."""
    import numpy as np
    import torch
    from torch.utils.data import DataLoader

    dev = next(encoder.parameters()).device
    pooled, norms = [], []
    with torch.no_grad():
        for x, _ in DataLoader(dataset, batch_size=batch_size):
            tokens = encoder(x.to(dev))
            pooled.append(tokens.mean(1).double().cpu().numpy())
            norms.append(torch.linalg.vector_norm(projector(tokens), dim=-1).flatten().cpu())
    return np.concatenate(pooled), float(torch.cat(norms).mean())


def embedding_norm(model_dir: Path | None) -> float | None:
    """Mean L2 norm of the VLM's input-embedding rows, read from its safetensors files without
    loading the model (`*embed_tokens.weight`). None when no VLM directory is available."""
    if model_dir is None:
        return None
    import torch
    from safetensors import safe_open

    files = sorted(Path(model_dir).glob("*.safetensors"))
    for path in files:
        with safe_open(str(path), "pt") as f:
            for key in f.keys():
                if key.endswith("embed_tokens.weight"):
                    sl = f.get_slice(key)
                    rows = sl.get_shape()[0]
                    total = 0.0
                    for i in range(0, rows, 8192):   # bounded memory for 150k-row vocabularies
                        total += float(torch.linalg.vector_norm(sl[i:i + 8192].float(), dim=1).sum())
                    return total / rows
    raise ValueError(f"{model_dir}: no '*embed_tokens.weight' tensor in "
                     f"{[p.name for p in files] or 'any *.safetensors file'}")
