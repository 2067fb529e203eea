"""`project` stage: tesseract -> elevation max -> R^4-compensated dB channels, one Zarr v3
store per sequence (`parts/<seq>/radar.zarr`), plus train-split statistics (`stats.json`).

Partitioned: a partition is one sequence and its fingerprint covers only that sequence's
frame records and tesseract identities, so adding a sequence re-projects only that one.
Per-frame work runs on dask.distributed: `scheduler: threads` (one in-process worker with
`workers` threads; the inflaters release the GIL), `processes` (`workers` single-threaded
processes) or a `tcp://host:port` scheduler whose workers see the same file system.
"""
from __future__ import annotations

import atexit
import hashlib
import json
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

from schemas.project import ProjectConfig
from typing import Annotated, TypedDict
from artifacts.view import Artifact
from stages.common.inputs import Reads


class Inputs(TypedDict):
    """The typed view of what `project` reads (stages/common/inputs.py)."""
    ingest: Annotated[Artifact, Reads("train", "val", "test")]

def partitions(cfg: ProjectConfig, inputs: Inputs) -> dict[str, str]:
    ingest = inputs["ingest"]
    by_seq = _frames_by_seq(ingest)
    return {str(seq): _fingerprint(frames, ingest.outputs["geometry"])
            for seq, frames in sorted(by_seq.items())}


def run_partition(cfg: ProjectConfig, inputs: Inputs, name: str, out: Path,
                  scratch: Path) -> dict:
    import numpy as np

    from stages.common.progress import track
    from stages.kradar.errors import KradarError
    from stages.kradar.fingerprint import root_relative
    from stages.kradar.geometry import geometry as get_geometry
    from stages.kradar.projection import channel_names
    from stages.kradar.elevation import MAPS
    from stages.kradar.zarr_io import create_elevation, create_radar

    ingest = inputs["ingest"]
    frames = _frames_by_seq(ingest, [name]).get(int(name))
    if not frames:
        raise ValueError(f"project: sequence {name} has no frames in the ingest artifact")
    geo = get_geometry(ingest.outputs["geometry"])
    names = channel_names(cfg.channels, geo)
    radar = create_radar(out, [f["frame_id"] for f in frames], names, geo.range_m,
                         geo.azimuth_deg)
    elevation = create_elevation(radar, list(MAPS)) if cfg.elevation_maps else None
    total = np.zeros(len(names))
    total_sq = np.zeros(len(names))
    count = 0
    # A tesseract ingest flagged (missing, bad header) is not read: NaN like an unreadable one.
    bad = [{"frame_id": f["frame_id"], "reason": f["faults"]["tesseract"],
            "file": root_relative(f["files"]["tesseract"])} for f in frames
           if "tesseract" in f.get("faults", {})]
    todo = [i for i, f in enumerate(frames) if "tesseract" not in f.get("faults", {})]
    for i in sorted(set(range(len(frames))) - set(todo)):
        radar[i] = np.nan  # stored, so the chunk exists: a missing chunk means damage (zarr_io)
        if elevation is not None:
            elevation[i] = np.nan
    tasks = [(frames[i]["files"]["tesseract"], geo.name, cfg.channels, cfg.inflater,
              cfg.elevation_maps) for i in todo]
    results = _map_frames(tasks, cfg.scheduler, cfg.workers)
    for t, result in track(results, f"project sequence {name}", total=len(tasks)):
        i = todo[t]
        frame = frames[i]
        if isinstance(result, str):
            if cfg.on_bad_frame == "fail":
                raise KradarError(f"project: frame {frame['frame_id']}: {result}",
                                  frame["files"]["tesseract"])
            bad.append({"frame_id": frame["frame_id"], "reason": result,
                        "file": root_relative(frame["files"]["tesseract"])})
            radar[i] = np.nan  # a stored NaN chunk: a missing one means damage (zarr_io)
            if elevation is not None:
                elevation[i] = np.nan
            continue
        if elevation is not None:
            result, elevation[i] = result
        radar[i] = result
        values = result.reshape(len(names), -1).astype(np.float64)
        total += values.sum(axis=1)
        total_sq += (values * values).sum(axis=1)
        count += values.shape[1]
    bad.sort(key=lambda b: b["frame_id"])
    if bad:
        print(f"project: sequence {name}: {len(bad)} frame(s) unreadable, written as NaN: "
              + "; ".join(f"{b['frame_id']}: {b['reason']}" for b in bad[:3]), file=sys.stderr)
    return {"seq": int(name), "split": frames[0]["split"], "n_frames": len(frames),
            "sum": total.tolist(), "sumsq": total_sq.tolist(), "count": count,
            "bad_frames": bad}


def finalize(cfg: ProjectConfig, inputs: Inputs, parts: Mapping[str, tuple[Path, dict]],
             out: Path) -> dict:
    import numpy as np

    from stages.kradar.geometry import geometry as get_geometry
    from stages.kradar.projection import channel_names
    from stages.kradar.zarr_io import write_json

    geo = get_geometry(inputs["ingest"].outputs["geometry"])
    names = channel_names(cfg.channels, geo)
    train = {n: s for n, (_, s) in parts.items() if s["split"] == "train" and s["count"]}
    if not train:
        raise ValueError("project: no train-split sequence among the partitions "
                         f"{sorted(parts)}; normalisation statistics need at least one")
    total = np.sum([s["sum"] for s in train.values()], axis=0)
    total_sq = np.sum([s["sumsq"] for s in train.values()], axis=0)
    count = sum(s["count"] for s in train.values())
    mean = total / count
    std = np.sqrt(np.maximum(total_sq / count - mean * mean, 0.0))
    std = np.where(std > 1e-12, std, 1.0)  # a constant channel is left unscaled
    write_json(out / "stats.json", {"channel": names, "mean": mean.tolist(), "std": std.tolist(),
                                    "count": count, "sequences": sorted(int(n) for n in train)})
    bad = [b for _, s in parts.values() for b in s["bad_frames"]]
    from stages.kradar.elevation import MAPS

    return {"channels": names, "shape": [len(names), geo.n_range, geo.n_azimuth],
            "geometry": geo.name, "n_frames": sum(s["n_frames"] for _, s in parts.values()),
            "bad_frames": bad, "elevation_maps": list(MAPS) if cfg.elevation_maps else []}


# ---------------------------------------------------------------------------- per frame


def project_file(path: str, geometry_name: str, channels: int, inflater: str,
                 elevation_maps: bool = False):
    """Worker task: one tesseract -> (C, R, A) float32 (with `elevation_maps`: and its
    `stages.kradar.elevation` maps), or the reason it cannot be read."""
    from stages.kradar.errors import KradarError
    from stages.kradar.geometry import geometry as get_geometry
    from stages.kradar.matfile import read_arrdrea
    from stages.kradar.projection import project

    geo = get_geometry(geometry_name)
    try:
        if elevation_maps:      # the whole (D, R, E, A) array: its maximum over E is the same
            whole = read_arrdrea(path, inflater=inflater, expected_shape=geo.shape)
            max_el = whole.max(axis=2)
        else:
            max_el = read_arrdrea(path, reduce="max_elevation", inflater=inflater,
                                  expected_shape=geo.shape)
    except KradarError as e:
        return e.reason
    except OSError as e:
        return f"cannot read ({e.strerror or e})"
    if not elevation_maps:
        return project(max_el, geo, channels)
    from stages.kradar.elevation import elevation_maps as maps

    return project(max_el, geo, channels), maps(whole.sum(axis=0), geo.elevation_deg)


def _map_frames(tasks: list[tuple], scheduler: str, workers: int) -> Iterator[tuple[int, object]]:
    """Run `project_file` over tasks; yield (index, result) as they finish, with at most
    2 tasks per worker in flight so memory stays bounded at any sequence length."""
    from distributed import as_completed

    client = _client(scheduler, workers)
    window = max(2, 2 * workers)
    pending = iter(enumerate(tasks))
    futures = {}

    def submit_next():
        item = next(pending, None)
        if item is None:
            return None
        future = client.submit(project_file, *item[1], pure=False)
        futures[future] = item[0]
        return future

    queue = as_completed([f for f in (submit_next() for _ in range(window)) if f is not None])
    for future in queue:
        i = futures.pop(future)
        yield i, future.result()
        future.release()
        new = submit_next()
        if new is not None:
            queue.add(new)


_CLIENTS: dict[tuple[str, int], object] = {}


def _client(scheduler: str, workers: int):
    """One dask client per (scheduler, workers) and process, reused across partitions."""
    key = (scheduler, workers)
    if key in _CLIENTS:
        return _CLIENTS[key]
    import logging

    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.WARNING)
    if scheduler == "threads":
        cluster = LocalCluster(n_workers=1, threads_per_worker=workers, processes=False,
                               dashboard_address=":0", worker_dashboard_address=":0")
        client = Client(cluster)
    elif scheduler == "processes":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0", worker_dashboard_address=":0")
        client = Client(cluster)
    elif "://" in scheduler:
        client = Client(scheduler)
    else:
        raise ValueError(f"project.scheduler must be threads, processes or a dask address "
                         f"(tcp://host:port), not {scheduler!r}")
    _CLIENTS[key] = client
    return client


@atexit.register
def close_clients() -> None:
    """Close the clients (and local clusters) this process started."""
    while _CLIENTS:
        _, client = _CLIENTS.popitem()
        cluster = getattr(client, "cluster", None)
        client.close()
        if cluster is not None:
            cluster.close()


# ---------------------------------------------------------------------------- fingerprints


def _frames_by_seq(ingest, parts=None) -> dict[int, list[dict]]:
    from stages.common.frames import read_frames

    by_seq: dict[int, list[dict]] = {}
    for frame in read_frames(ingest, parts):
        by_seq.setdefault(frame["seq"], []).append(frame)
    return by_seq


def _fingerprint(frames: list[dict], geometry: str) -> str:
    """Digest of one sequence's frame records and the identity of its tesseracts.

    Paths enter relative to their K-RADAR root and a tesseract's identity is its size and last
    bytes, not its mtime, which a copy or a re-simulation changes (stages/kradar/fingerprint.py).
    """
    from stages.kradar.fingerprint import root_relative, tail_identity

    h = hashlib.blake2b(digest_size=20)
    h.update(json.dumps({"geometry": geometry}).encode())
    for frame in frames:
        record = {**frame, "files": {k: root_relative(v) for k, v in frame["files"].items()}}
        h.update(json.dumps(record, sort_keys=True).encode())
        h.update(tail_identity(frame["files"]["tesseract"]).encode())
    return h.hexdigest()
