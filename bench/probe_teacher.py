"""Diagnostic: do the teacher's pooled tokens carry object counts that generalise to unseen
sequences? The same ridge probes as `align`'s Stage-1 report (stages/training/probes.py: train
split -> val split, λ by leave-sequences-out CV on train) on a store's `teacher` artifact.

    python bench/probe_teacher.py STORE_DIR

Prints the val count RMSE and bus/truck accuracy of the probes next to their trivial baselines
(predict the train mean / the majority), then one JSON line. On the demo with the random
SigLIP teacher it does not beat the mean (decision 0066, issue 5 notes).
"""
from __future__ import annotations

import glob
import json
import sys
from pathlib import Path

import numpy as np
import zarr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from schemas.align import AlignConfig  # noqa: E402
from stages.training.probes import probe_labels, probe_metrics  # noqa: E402


def main(store: str) -> None:
    fov = AlignConfig()                 # the field of view align's probes count objects in
    labels = {}
    ingest = json.load(open(f"{store}/refs/ingest.json"))["key"]
    for path in glob.glob(f"{store}/objects/ingest/{ingest}/parts/*/frames.jsonl"):
        for line in open(path):
            r = json.loads(line)
            labels[r["frame_id"]] = (r["split"], probe_labels(r, fov.fov_max_range_m,
                                                              fov.fov_max_abs_azimuth_deg))
    rows = {"train": ([], [], []), "val": ([], [], [])}
    key = json.load(open(f"{store}/refs/teacher.json"))["key"]  # the current teacher artifact
    for part in sorted(glob.glob(f"{store}/objects/teacher/{key}/parts/*/teacher.zarr")):
        g = zarr.open_group(part, mode="r")
        for fid, tok in zip(g["frame_id"][:], g["tokens"][:]):
            split, y = labels[str(fid)]
            if split in rows:
                x_, y_, seq = rows[split]
                x_.append(tok.ravel())          # every token: where in the image counts
                y_.append(y)
                seq.append(str(fid).split("/")[0])
    (xt, yt, groups), (xv, yv, _) = rows["train"], rows["val"]
    m = probe_metrics(np.array(xt, float), yt, np.array(xv, float), yv, groups)
    print(f"val count RMSE   {m['probe_count_rmse']:.3f}  "
          f"(predict the train mean: {m['probe_count_rmse_mean_baseline']:.3f})")
    print(f"val bus/truck acc {m['probe_bus_truck_acc']:.3f}  "
          f"(majority: {m['probe_bus_truck_acc_majority_baseline']:.3f})")
    print(json.dumps({"frames": {"train": len(yt), "val": len(yv)}, **m}))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ".pipeline")
