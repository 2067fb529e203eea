"""Benchmark of the per-frame `project` work at full K-RADAR geometry (64, 256, 37, 107).

    python bench/project.py [--frames 4] [--dir /tmp/bench-project] [--keep]

Simulates a few full-geometry frames (or reuses them with --keep), then measures per frame:
* scipy: `scipy.io.loadmat` + numpy max over elevation (the reference path);
* ours: `stages.project.project_file` (libdeflate one-shot inflate, elevation max, 5 channels);
  the ISA-L streaming variant is reported too;
* the inflate floor: libdeflate alone on the same zlib stream, already in memory;
* peak RSS of a worker process running `project_file` over all frames;
* wall time of all frames on the stage's dask path with 1 vs 2 worker processes.
Files are in the page cache (just written), so this measures CPU, not the disk. The last line
is JSON: {"speedup_vs_scipy", "fraction_of_inflate_floor", "peak_rss_mb", "two_worker_scaling"}.
"""
from __future__ import annotations

import argparse
import json
import mmap
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _median_time(fn, items) -> float:
    times = []
    for item in items:
        t = time.perf_counter()
        fn(item)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _peak_rss_mb(files: list[Path], inflater: str) -> float:
    """Peak RSS (VmHWM) of a fresh process that projects every frame once. Not ru_maxrss:
    Linux carries the parent's high-water mark into a forked-and-exec'd child's."""
    code = ("import sys; from stages.project import project_file\n"
            "for p in sys.argv[2:]: project_file(p, 'full', 5, sys.argv[1])\n"
            "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
            "print(int(hwm.split()[1]) / 1024)")
    out = subprocess.run([sys.executable, "-c", code, inflater, *map(str, files)], check=True,
                         capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1]).stdout
    return float(out.strip().splitlines()[-1])


def _dask_wall(files: list[Path], workers: int) -> float:
    from stages import project

    tasks = [(str(p), "full", 5, "libdeflate") for p in files] * 2  # two passes: steadier
    list(project._map_frames(tasks[:workers], "processes", workers))  # warm the workers
    t = time.perf_counter()
    results = list(project._map_frames(tasks, "processes", workers))
    wall = time.perf_counter() - t
    assert all(not isinstance(r, str) for _, r in results), results
    project.close_clients()
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()) / "bench-project")
    ap.add_argument("--keep", action="store_true", help="keep (and reuse) the simulated frames")
    args = ap.parse_args()
    os.environ.setdefault("PIPELINE_PROGRESS", "0")

    import numpy as np
    import scipy.io
    import deflate

    from stages.kradar.matfile import inspect_arrdrea, read_arrdrea
    from stages.kradar.simulator import simulate_tree
    from stages.project import project_file

    files = sorted(args.dir.glob("*/radar_tesseract/*.mat"))
    if len(files) < args.frames:
        shutil.rmtree(args.dir, ignore_errors=True)
        t = time.perf_counter()
        simulate_tree(args.dir, "full", [38], args.frames, seed=0)
        print(f"simulated {args.frames} full-geometry frames in {time.perf_counter() - t:.1f} s")
        files = sorted(args.dir.glob("*/radar_tesseract/*.mat"))
    files = files[: args.frames]
    mb = statistics.mean(p.stat().st_size for p in files) / 1e6
    print(f"{len(files)} files, {mb:.0f} MB each on disk")

    t_scipy = _median_time(lambda p: scipy.io.loadmat(p)["arrDREA"].max(axis=2), files)
    t_ours = _median_time(lambda p: project_file(str(p), "full", 5, "libdeflate"), files)
    t_isal = _median_time(lambda p: project_file(str(p), "full", 5, "isal"), files)

    def inflate_only(p: Path) -> None:
        """The floor: libdeflate on the zlib stream, mapped from the page cache as the
        fast path reads it, with no header parsing, reduction or projection."""
        info = inspect_arrdrea(p)
        with open(p, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
            view = memoryview(m)[info.element_offset + 8:
                                 info.element_offset + 8 + info.element_nbytes]
            deflate.zlib_decompress(view, info.matrix_nbytes)
            view.release()

    t_floor = _median_time(inflate_only, files)
    same = np.array_equal(read_arrdrea(files[0], reduce="max_elevation"),
                          scipy.io.loadmat(files[0])["arrDREA"].max(axis=2))
    rss, rss_isal = _peak_rss_mb(files, "libdeflate"), _peak_rss_mb(files, "isal")
    wall1, wall2 = _dask_wall(files, 1), _dask_wall(files, 2)

    print(f"scipy.io.loadmat + max : {t_scipy:6.2f} s/frame")
    print(f"project (libdeflate)   : {t_ours:6.2f} s/frame   identical max: {same}")
    print(f"project (isal, stream) : {t_isal:6.2f} s/frame")
    print(f"libdeflate inflate only: {t_floor:6.2f} s/frame")
    print(f"peak RSS of one worker : {rss:6.0f} MB (isal streaming: {rss_isal:.0f} MB)")
    print(f"dask processes, {2 * len(files)} frames: "
          f"1 worker {wall1:.2f} s, 2 workers {wall2:.2f} s")
    if not args.keep:
        shutil.rmtree(args.dir, ignore_errors=True)
    print(json.dumps({"speedup_vs_scipy": round(t_scipy / t_ours, 3),
                      "fraction_of_inflate_floor": round(t_floor / t_ours, 3),
                      "peak_rss_mb": round(rss, 1),
                      "two_worker_scaling": round(wall1 / wall2, 3)}))


if __name__ == "__main__":
    main()
