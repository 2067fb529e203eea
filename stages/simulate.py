"""`simulate` stage: a K-RADAR-format tree written by the scene simulator (demo profile).

Partitioned per sequence: partition `<seq>` IS the sequence folder, so the artifact's `parts/`
is a K-RADAR root (`parts/<seq>/info_label/...`) that `ingest` with `source: sim` reads as it
would read a real one. A sequence draws only from its own seed, so its key and files do not
depend on the other sequences: simulating one more sequence writes only that one. Pending
sequences are simulated in `workers` parallel processes, each committed as it finishes.
A `simulate.scenes` entry (route, weather, severity) is one more sequence; only its own entry is
in its key, so a new scene simulates only itself (`pipeline sweep`; decision 0210).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

from schemas.simulate import SimulateConfig, simulated_sequences
from typing import TypedDict


class Inputs(TypedDict):
    """The typed view of what `simulate` reads (stages/common/inputs.py); nothing: it writes
    K-RADAR trees from its config."""


def partitions(cfg: SimulateConfig, inputs: Inputs) -> dict[str, str]:
    return {str(seq): "" for seq in simulated_sequences(cfg)}


def _job(cfg: SimulateConfig, name: str, out: Path) -> tuple:
    scene = cfg.scenes.get(int(name))
    return (out, cfg.geometry, int(name), cfg.frames_per_sequence, cfg.seed, cfg.label_version,
            cfg.frame_stride, cfg.extra_frames_per_sequence,
            None if scene is None else scene.model_dump(mode="json"))


def _simulate(out, geometry, seq, frames, seed, label_version, stride, extra, scene) -> dict:
    from stages.kradar.simulator import simulate_sequence

    return simulate_sequence(out, geometry, seq, frames, seed, label_version=label_version,
                             frame_stride=stride, extra_frames=extra, scene=scene)


def run_partition(cfg: SimulateConfig, inputs: Inputs, name: str, out: Path,
                  scratch: Path) -> dict:
    return _simulate(*_job(cfg, name, out))


def run_partitions(cfg: SimulateConfig, inputs: Inputs, jobs: Mapping[str, tuple[Path, Path]],
                   done: Callable[[str, dict], None]) -> None:
    """Every pending sequence, `cfg.workers` at a time; `done` commits each as it finishes."""
    from stages.common.progress import track

    label = f"simulate {len(jobs)} sequences ({cfg.geometry})"
    if cfg.workers <= 1 or len(jobs) == 1:
        for name, (out, _) in track(list(jobs.items()), label):
            done(name, _simulate(*_job(cfg, name, out)))
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("forkserver")  # no fork of a threaded parent
    with ProcessPoolExecutor(min(cfg.workers, len(jobs)), mp_context=ctx) as pool:
        futures = {pool.submit(_simulate, *_job(cfg, name, out)): name
                   for name, (out, _) in jobs.items()}
        for future in track(as_completed(futures), label, len(futures)):
            done(futures[future], future.result())


def finalize(cfg: SimulateConfig, inputs: Inputs, parts: Mapping[str, tuple[Path, dict]],
             out: Path) -> dict:
    summaries = [s for _, s in parts.values()]
    return {"sequences": sorted(s["seq"] for s in summaries),
            "n_frames": sum(s["n_frames"] for s in summaries), "geometry": cfg.geometry}
