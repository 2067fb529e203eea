"""Hand-built `ingest` / `project` / `teacher` artifacts for the Stage 1 tests.

Each frame holds 0–3 point targets; radar channel 0 carries their blobs, so the object count is
visible in the radar. Teacher tokens are a fixed random function of where the targets are, so an
encoder can learn them and a constant (mean) prediction cannot.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from artifacts.view import Artifact

SEQS = {"1": "train", "2": "train", "3": "train", "4": "val"}


def _radar_frame(rng, objs, shape):
    c, r, a = shape
    x = rng.normal(0.0, 0.3, size=shape).astype(np.float32)
    rr, aa = np.meshgrid(np.arange(r), np.arange(a), indexing="ij")
    for ri, ai, _ in objs:
        x[0] += 4.0 * np.exp(-((rr - ri) ** 2 + (aa - ai) ** 2) / 4.0)
        x[1] += 2.0 * np.exp(-((rr - ri) ** 2 + (aa - ai) ** 2) / 4.0)
    x[-2] = rr * 0.5          # range (m) and azimuth (deg) coordinate channels
    x[-1] = (aa - a / 2) * 2.0
    return x


def build_fixture(root: Path, frames_per_seq: int = 16, shape=(5, 32, 32), grid=(2, 2),
                  dim: int = 8, chunk: int = 4, seed: int = 0) -> dict[str, Artifact]:
    """Write the three artifacts under `root` and return them keyed by stage name."""
    import zarr

    rng = np.random.default_rng(seed)
    c, r, a = shape
    n_tok = grid[0] * grid[1]
    basis = rng.normal(size=(n_tok, 3, dim)).astype(np.float32)
    records, parts, tparts = [], {}, {}
    all_radar = []
    for seq, split in SEQS.items():
        radar = np.empty((frames_per_seq, *shape), np.float32)
        tokens = np.empty((frames_per_seq, n_tok, dim), np.float32)
        ids = []
        for i in range(frames_per_seq):
            fid = f"{seq}/{i:05d}"
            k = int(rng.integers(0, 4))
            objs = [(int(rng.integers(2, r - 2)), int(rng.integers(2, a - 2)),
                     "Bus or Truck" if rng.random() < 0.3 else "Sedan") for _ in range(k)]
            radar[i] = _radar_frame(rng, objs, shape)
            feat = np.zeros((n_tok, 3), np.float32)
            for ri, ai, cls in objs:
                t = (ri * grid[0] // r) * grid[1] + ai * grid[1] // a
                feat[t] += [1.0, ri / r, 1.0 if cls == "Bus or Truck" else 0.0]
            tokens[i] = np.einsum("tk,tkd->td", feat, basis) + 0.5
            ids.append(fid)
            records.append({
                "frame_id": fid, "seq": int(seq), "split": split, "weather": "normal",
                "files": {"camera": str(root / "cam" / f"{seq}_{i}.png")},
                "objects": [{"class": cls, "range_m": ri * 0.5, "azimuth_deg": (ai - a / 2) * 2.0}
                            for ri, ai, cls in objs]})
        if split == "train":
            all_radar.append(radar)
        for base, store, name, data, dims in (
                ("project", "radar.zarr", "radar", radar, ["frame", "channel", "range", "azimuth"]),
                ("teacher", "teacher.zarr", "tokens", tokens, ["frame", "token", "dim"])):
            g = zarr.open_group(str(root / base / "parts" / seq / store), mode="w")
            arr = g.create_array(name, shape=data.shape, chunks=(chunk, *data.shape[1:]),
                                 dtype="float32", dimension_names=dims)
            arr[:] = data
            g.create_array("frame_id", shape=(len(ids),), dtype=str,
                           dimension_names=["frame"])[:] = np.array(ids)
            if base == "project":       # the bins' coordinates, as `project` writes them
                g.create_array("range_m", shape=(r,), dtype="float64",
                               dimension_names=["range"])[:] = np.arange(r) * 0.5
                g.create_array("azimuth_deg", shape=(a,), dtype="float64",
                               dimension_names=["azimuth"])[:] = (np.arange(a) - a / 2) * 2.0
        parts[seq] = tparts[seq] = {}
    train = np.concatenate(all_radar)
    stats = {"channel": [f"ch{i}" for i in range(c)],
             "mean": train.mean((0, 2, 3)).tolist(), "std": train.std((0, 2, 3)).tolist()}
    (root / "project" / "stats.json").write_text(json.dumps(stats))
    (root / "ingest").mkdir(parents=True, exist_ok=True)
    (root / "ingest" / "frames.jsonl").write_text(
        "".join(json.dumps(rec) + "\n" for rec in records))
    return {
        "ingest": Artifact("ingest", "i" * 64, root / "ingest", {"outputs": {"n_frames": len(records)}}),
        "project": Artifact("project", "p" * 64, root / "project",
                            {"outputs": {"channels": stats["channel"]}, "partitions": parts}),
        "teacher": Artifact("teacher", "t" * 64, root / "teacher",
                            {"outputs": {"dim": dim, "n_tokens": n_tok, "grid": list(grid),
                                         "n_frames": len(records)}, "partitions": tparts}),
    }
