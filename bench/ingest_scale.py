"""`ingest` at K-RADAR scale: 58 sequences, ≈ 35k frames (bench/kradar_tree.py), target ≤ 30 s
and ≤ 1 GB peak RSS (docs/performance.md).

    python bench/ingest_scale.py [--root /tmp/kradar-scale] [--frames 35000] [--repeat 1]

Generates the tree once (reused when `--root` holds one of the same size), then runs the real
command a user runs, `pipeline run -c paper --until ingest` with `ingest.roots` = the tree and
all 58 sequences in the split (Table II's val/test, every other sequence train), in a fresh
store, as a child process: wall time, CPU time and the child's peak RSS (getrusage; the load
average is printed because a shared machine stretches the wall time). The floor is one
Python pass that reads every label file and stats every sensor file (what ingest must touch);
the ratio says how far ingest is from it. Last line: JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
VAL, TEST = [5, 7, 23], [18, 38, 42, 46]


def ensure_tree(root: Path, n_seq: int, n_frames: int) -> dict:
    from kradar_tree import frame_counts, make_tree

    want = sum(frame_counts(n_seq, n_frames).values())
    marker = root / "_tree.json"
    if marker.is_file() and json.loads(marker.read_text()).get("frames") == want:
        return json.loads(marker.read_text())
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    t0 = time.perf_counter()
    info = make_tree(root, n_seq, n_frames)
    info["generate_s"] = round(time.perf_counter() - t0, 2)
    marker.write_text(json.dumps(info))
    return info


def floor_pass(root: Path) -> float:
    """Read every label file, stat every tesseract and camera file: the I/O ingest cannot skip."""
    t0 = time.perf_counter()
    n = 0
    for seq in os.scandir(root):
        if not seq.is_dir():
            continue
        for sub in ("info_label", "radar_tesseract", "cam-front"):
            for entry in os.scandir(os.path.join(seq.path, sub)):
                if sub == "info_label":
                    with open(entry.path, "rb") as f:
                        n += len(f.read())
                else:
                    n += entry.stat().st_size
    return time.perf_counter() - t0


# The stub tree's weathers are drawn at random, not K-RADAR's: a train sequence may be foggy.
# This bench measures scale, not the split, so the held-out-weather check is off here.
NO_HELDOUT = ("-s", "ingest.heldout_weathers=[]")


def run_ingest(root: Path, n_seq: int, store: Path, extra: list[str]) -> dict:
    train = [s for s in range(1, n_seq + 1) if s not in VAL + TEST]
    cmd = [sys.executable, "-m", "pipeline", "run", "-c", "paper", "--until", "ingest",
           "--store", str(store), "--json", "-s", f"ingest.roots=[{root}]",
           "-s", f"ingest.split.train={train}", *NO_HELDOUT, *extra]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PIPELINE_PROGRESS": "0"}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    out, err = proc.communicate()
    seconds = time.perf_counter() - t0
    # the peak of this process's waited-for children: only the pipeline child has run
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    rss_mb = usage.ru_maxrss / 1024
    if proc.returncode:
        raise SystemExit(f"ingest failed (rc {proc.returncode}):\n{err[-3000:]}")
    stage = json.loads(out)["stages"][-1]
    manifest = json.loads(subprocess.run(
        [sys.executable, "-m", "pipeline", "show", "ingest", "-c", "paper", "--store",
         str(store), "--json", "-s", f"ingest.roots=[{root}]", "-s",
         f"ingest.split.train={train}", *NO_HELDOUT, *extra],
        cwd=ROOT, env=env, capture_output=True, text=True).stdout)
    return {"seconds": round(seconds, 2), "stage_seconds": stage.get("seconds"),
            "cpu_seconds": round(usage.ru_utime + usage.ru_stime, 2),
            "load_average": round(os.getloadavg()[0], 1),
            "peak_rss_mb": round(rss_mb, 1), "n_frames": manifest["outputs"]["n_frames"],
            "n_quarantined": manifest["outputs"]["n_quarantined"], "stderr_tail": err[-300:]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, default=Path(tempfile.gettempdir()) / "kradar-scale")
    ap.add_argument("--sequences", type=int, default=58)
    ap.add_argument("--frames", type=int, default=35_000)
    ap.add_argument("-s", "--set", action="append", default=[],
                    help="extra -s overrides for the pipeline run")
    a = ap.parse_args(argv)
    tree = ensure_tree(a.root, a.sequences, a.frames)
    print(f"tree: {tree}", file=sys.stderr)
    floor = floor_pass(a.root)
    store = Path(tempfile.mkdtemp(prefix="ingest-scale-store-"))
    try:
        extra = [x for s in a.set for x in ("-s", s)]
        result = run_ingest(a.root, a.sequences, store, extra)
    finally:
        shutil.rmtree(store, ignore_errors=True)
    print(result.pop("stderr_tail"), file=sys.stderr)
    result.update({"frames_in_tree": tree["frames"], "sequences": a.sequences,
                   "floor_seconds": round(floor, 2),
                   "ratio_to_floor": round(result["seconds"] / max(floor, 1e-9), 1),
                   "target_seconds": 30, "target_rss_mb": 1024,
                   "ok": result["seconds"] <= 30 and result["peak_rss_mb"] <= 1024})
    print(json.dumps(result))


if __name__ == "__main__":
    main()
