"""`project` on a dask.distributed cluster of several worker processes: a worker SIGKILLed in
the middle of a partition costs only a retry of its in-flight frames; the partition comes out
complete and byte-identical to an undisturbed run (never a partial partition)."""
from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from artifacts.view import Artifact
from schemas.ingest import IngestConfig, SplitConfig
from schemas.project import ProjectConfig
from stages import ingest, project

N_FRAMES = 160
SEQ = 38


@pytest.fixture(scope="module")
def long_sequence(tmp_path_factory):
    from stages.kradar.simulator import simulate_tree

    base = tmp_path_factory.mktemp("cluster")
    root = base / "tree"
    simulate_tree(root, "test", [SEQ], N_FRAMES, seed=5)
    cfg = IngestConfig(source="kradar", roots=[str(root)], geometry="test",
                       split=SplitConfig(train=[SEQ], val=[], test=[]), heldout_weathers=[])
    out = base / "ingest"
    part = out / "parts" / str(SEQ)
    part.mkdir(parents=True)
    summary = ingest.run_partition(cfg, {}, str(SEQ), part, base)
    outputs = ingest.finalize(cfg, {}, {str(SEQ): (part, summary)}, out)
    assert outputs["n_frames"] == N_FRAMES
    return base, Artifact("ingest", "i" * 64, out, {"outputs": outputs,
                                                    "partitions": {str(SEQ): {}}},
                          roots=(root,))


def _chunks(part_dir):
    return sorted((part_dir / "radar.zarr" / "radar").rglob("c/*/*/*/*"))


def test_worker_killed_mid_partition_is_retried(long_sequence):
    from distributed import Client, LocalCluster

    base, ing = long_sequence
    clean = base / "clean"
    clean.mkdir()
    project.run_partition(ProjectConfig(workers=1), {"ingest": ing}, str(SEQ), clean, base)

    with LocalCluster(n_workers=3, threads_per_worker=1, processes=True,
                      dashboard_address=":0", worker_dashboard_address=":0") as cluster, \
            Client(cluster) as watcher:
        cfg = ProjectConfig(scheduler=cluster.scheduler_address, workers=3)
        out = base / "killed"
        out.mkdir()
        result: dict = {}

        def partition():
            try:
                result["summary"] = project.run_partition(cfg, {"ingest": ing}, str(SEQ), out,
                                                          base)
            except BaseException as e:  # noqa: BLE001 - reported by the assertion below
                result["error"] = e

        worker = threading.Thread(target=partition)
        worker.start()
        killed = None
        deadline = time.monotonic() + 120
        while worker.is_alive() and time.monotonic() < deadline:
            busy = [a for a, keys in watcher.processing().items() if keys]
            if len(_chunks(out)) >= 8 and busy:       # some frames done, some in flight
                pid = watcher.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed = (busy[0], pid, len(_chunks(out)))
                break
            time.sleep(0.005)
        assert killed is not None and worker.is_alive(), "the partition ended before the kill"
        worker.join(180)
        project.close_clients()
        assert not worker.is_alive()
        assert "error" not in result, result.get("error")
        assert killed[2] < N_FRAMES                   # killed mid-partition
        with pytest.raises(ProcessLookupError):      # that worker process is gone
            os.kill(killed[1], 0)

    summary = result["summary"]
    assert summary["n_frames"] == N_FRAMES and summary["bad_frames"] == []
    from stages.kradar.zarr_io import open_radar

    radar, ids = open_radar(out)
    assert len(ids) == N_FRAMES and np.isfinite(radar[:]).all()   # no frame left unwritten
    got, want = _chunks(out), _chunks(clean)
    assert len(got) == len(want) == N_FRAMES
    assert all(a.read_bytes() == b.read_bytes() for a, b in zip(got, want))
