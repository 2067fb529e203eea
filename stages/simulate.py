"""`simulate` stage: a K-RADAR-format tree written by the scene simulator (demo profile).

The tree is an artifact like any other, keyed by this config section, so `ingest` with
`source: sim` reads `<artifact>/tree/` exactly as it would read a real K-RADAR root.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from schemas.simulate import SimulateConfig


def run(cfg: SimulateConfig, inputs: Mapping, out: Path, scratch: Path) -> dict:
    from stages.kradar.simulator import simulate_tree

    summary = simulate_tree(out / "tree", cfg.geometry, cfg.sequences, cfg.frames_per_sequence,
                            cfg.seed, label_version=cfg.label_version, workers=cfg.workers,
                            frame_stride=cfg.frame_stride,
                            extra_frames=cfg.extra_frames_per_sequence)
    return {"sequences": summary["sequences"], "n_frames": summary["n_frames"],
            "geometry": summary["geometry"]}
