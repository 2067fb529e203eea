"""Hand-built `ingest` / `project` / `align` artifacts for the `detect` tests.

Objects are BEV boxes placed on the radar grid; channel 0 carries a blob at each one (its
strength says the class), so a head can learn them. The `align` artifact holds a freshly
initialised Stage-1 encoder (the head must train over any encoder; fine-tuning is tested too).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from artifacts.view import Artifact

SEQS = {"1": ("train", "normal"), "2": ("train", "rain"), "3": ("val", "normal"),
        "4": ("test", "fog"), "5": ("test", "normal")}


def build_detect_fixture(root: Path, frames_per_seq: int = 12, shape=(5, 32, 16),
                         range_bin_m: float = 2.0, chunk: int = 4,
                         seed: int = 0, elevation: bool = False) -> dict[str, Artifact]:
    """Hand-made ingest / project / align artifacts. `elevation`: `project` also holds the
    elevation maps (`stages.kradar.elevation`), in which a truck's return reaches 18 degrees
    and a sedan's 6 (decision 0253)."""
    import torch
    import zarr

    from stages.nn.align_head import AlignHead
    from stages.nn.projector import Projector
    from stages.nn.radar_encoder import RadarEncoder
    from stages.training.checkpoint import save_align

    rng = np.random.default_rng(seed)
    c, n_r, n_a = shape
    az_bins = np.linspace(53, -53, n_a)      # physical azimuth of each stored index
    rr, aa = np.meshgrid(np.arange(n_r), np.arange(n_a), indexing="ij")
    records, parts, train = [], {}, []
    for seq, (split, weather) in SEQS.items():
        radar = np.empty((frames_per_seq, *shape), np.float32)
        heights = np.full((frames_per_seq, 3, n_r, n_a), -18.0, np.float32)   # top, n10, peak
        heights[:, 1] = 1.0
        ids = []
        for i in range(frames_per_seq):
            fid = f"{seq}/{i:05d}"
            x = rng.normal(0.0, 0.3, size=shape).astype(np.float32)
            objs = []
            for _ in range(int(rng.integers(0, 4))):
                ri, ai = int(rng.integers(3, n_r - 2)), int(rng.integers(2, n_a - 2))
                truck = rng.random() < 0.3
                rng_m, az = ri * range_bin_m, float(az_bins[ai])
                px, py = rng_m * math.cos(math.radians(az)), rng_m * math.sin(math.radians(az))
                x[0] += (6.0 if truck else 3.0) * np.exp(-((rr - ri) ** 2 + (aa - ai) ** 2) / 2)
                near = slice(max(0, ri - 1), ri + 2), slice(max(0, ai - 1), ai + 2)
                heights[i, 0][near] = 18.0 if truck else 6.0
                heights[i, 1][near] = 5.0 if truck else 2.0
                heights[i, 2][near] = 0.0
                objs.append({"class": "Bus or Truck" if truck else "Sedan", "x": px, "y": py,
                             "z": 0.0, "l": 10.0 if truck else 4.5, "w": 2.5 if truck else 1.8,
                             "h": 1.6, "heading_deg": float(rng.choice([0.0, 180.0])),
                             "range_m": rng_m, "azimuth_deg": az})
            radar[i] = x
            ids.append(fid)
            records.append({"frame_id": fid, "seq": int(seq), "split": split,
                            "weather": weather,
                            "files": {"camera": str(root / "cam" / f"{seq}_{i}.png")},
                            "objects": objs})
        if split == "train":
            train.append(radar)
        g = zarr.open_group(str(root / "project" / "parts" / seq / "radar.zarr"), mode="w")
        arr = g.create_array("radar", shape=radar.shape, chunks=(chunk, *shape),
                             dtype="float32",
                             dimension_names=["frame", "channel", "range", "azimuth"])
        arr[:] = radar
        if elevation:
            g.create_array("elevation", shape=heights.shape, chunks=(chunk, *heights.shape[1:]),
                           dtype="float32",
                           dimension_names=["frame", "map", "range", "azimuth"])[:] = heights
        g.create_array("frame_id", shape=(len(ids),), dtype=str,
                       dimension_names=["frame"])[:] = np.array(ids)
        # the bin coordinates `project` writes (the head's reference points use them)
        g.create_array("range_m", shape=(n_r,), dtype="float64",
                       dimension_names=["range"])[:] = np.arange(n_r) * range_bin_m
        g.create_array("azimuth_deg", shape=(n_a,), dtype="float64",
                       dimension_names=["azimuth"])[:] = az_bins
        parts[seq] = {}
    t = np.concatenate(train)
    stats = {"channel": [f"ch{i}" for i in range(c)], "mean": t.mean((0, 2, 3)).tolist(),
             "std": t.std((0, 2, 3)).tolist()}
    (root / "project" / "stats.json").write_text(json.dumps(stats))
    (root / "ingest").mkdir(parents=True, exist_ok=True)
    (root / "ingest" / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))

    torch.manual_seed(seed)
    config = {"encoder": {"in_channels": c, "pool": "avg", "grid": [2, 2], "n_queries": 4,
                          "input_shape": [n_r, n_a], "output_stride": 32},
              "projector": {"in_dim": 512, "hidden": 16, "output_norm": "layernorm"},
              "head": {"hidden": 16, "teacher_dim": 8}, "n_tokens": 4,
              "channels": stats["channel"], "stats": {"mean": stats["mean"], "std": stats["std"]}}
    (root / "align").mkdir(parents=True, exist_ok=True)
    save_align(root / "align", RadarEncoder(c, grid=(2, 2)), Projector(512, 16, "layernorm"),
               AlignHead(16, 8), config)
    metrics = {"probe_count_rmse": 1.0, "probe_count_rmse_mean_baseline": 1.2,
               "probe_bus_truck_acc": 0.8, "probe_bus_truck_acc_majority_baseline": 0.7}
    return {
        "ingest": Artifact("ingest", "i" * 64, root / "ingest", {"outputs": {}}),
        "project": Artifact("project", "p" * 64, root / "project",
                            {"outputs": {"channels": stats["channel"],
                                         "elevation_maps": (["top", "n_within", "peak"]
                                                            if elevation else [])},
                             "partitions": parts}),
        "align": Artifact("align", "a" * 64, root / "align", {"outputs": {"metrics": metrics}}),
    }
