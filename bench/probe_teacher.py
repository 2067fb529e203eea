"""Diagnostic: do the teacher's pooled tokens carry object counts that generalise to unseen
sequences? Ridge probe (train split -> val split) on a store's `teacher` artifact.

    python bench/probe_teacher.py STORE_DIR

Prints val RMSE per ridge strength next to predicting the train mean. On the demo with the
random SigLIP teacher it does not beat the mean (decision 0066, issue 5 notes).
"""
from __future__ import annotations

import glob
import json
import sys

import numpy as np
import zarr


def main(store: str) -> None:
    counts = {}
    ingest = json.load(open(f"{store}/refs/ingest.json"))["key"]
    for path in glob.glob(f"{store}/objects/ingest/{ingest}/parts/*/frames.jsonl"):
        for line in open(path):
            r = json.loads(line)
            counts[r["frame_id"]] = (r["split"], sum(
                1 for o in r["objects"] if abs(o["azimuth_deg"]) <= 53 and o["range_m"] <= 80))
    X, y, split = [], [], []
    key = json.load(open(f"{store}/refs/teacher.json"))["key"]  # the current teacher artifact
    for part in glob.glob(f"{store}/objects/teacher/{key}/parts/*/teacher.zarr"):
        g = zarr.open_group(part, mode="r")
        for fid, tok in zip(g["frame_id"][:], g["tokens"][:]):
            X.append(tok.ravel()); y.append(counts[fid][1]); split.append(counts[fid][0])
    X, y, split = np.array(X), np.array(y, float), np.array(split)
    tr, va = split == "train", split == "val"
    z = (X - X[tr].mean(0)) / (X[tr].std(0) + 1e-6)
    base = np.sqrt(np.mean((y[tr].mean() - y[va]) ** 2))
    for lam in (10, 100, 1000, 10000):
        w = np.linalg.solve(z[tr].T @ z[tr] + lam * np.eye(z.shape[1]),
                            z[tr].T @ (y[tr] - y[tr].mean()))
        rmse = np.sqrt(np.mean((z[va] @ w + y[tr].mean() - y[va]) ** 2))
        print(f"ridge {lam:>6}: val count RMSE {rmse:.2f}   (predict the train mean: {base:.2f})")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ".pipeline")
