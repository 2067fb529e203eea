"""The cost of `ingest`'s content identity (decision 0131) on a K-RADAR-sized index: 58
sequences, ~35k labelled frames (label + tesseract + camera per frame: ~105k files), with small
stub sensor files (the identity reads a tesseract's last 4 KB and a PNG whole, once; after that
only stats).

    python bench/identity_scale.py [--frames 35000] [--sequences 58] [--dir /tmp/kradar-stub]

Prints: the cold identity pass (every file read), the warm pass (stat + cache lookup, the
per-sequence file maps), the warm digest pass (what a key holds: stats and a signature per
sequence, no map; decision 0141), and the `pipeline status` no-op on that index next to the same
command on the simulated demo source, then one JSON line.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def make_tree(root: Path, n_seq: int, n_frames: int) -> None:
    per = n_frames // n_seq
    png = b"\x89PNG\r\n\x1a\n" + b"\0" * 1016
    for seq in range(1, n_seq + 1):
        d = root / str(seq)
        for sub in ("info_label", "info_calib", "radar_tesseract", "cam-front"):
            (d / sub).mkdir(parents=True, exist_ok=True)
        (d / "description.txt").write_text("urban,day,normal")
        (d / "info_calib" / "calib_radar_lidar.txt").write_text("frame difference,x,y\n0,-2.54,0.3\n")
        for i in range(per):
            idx = f"{i + 10:05d}"
            (d / "info_label" / f"{idx}_{idx}.txt").write_text(f"*seq{seq} frame {i}\n")
            (d / "radar_tesseract" / f"tesseract_{idx}.mat").write_bytes(os.urandom(64) * 128)
            (d / "cam-front" / f"cam-front_{idx}.png").write_bytes(png)


def status_seconds(store: Path, sets: list[str], repeat: int = 3) -> tuple[float, float]:
    """(best wall seconds, best CPU seconds: user + sys) of `pipeline status --json`; the CPU
    time is what a loaded shared machine does not inflate."""
    import resource

    env = {**os.environ, "PYTHONPATH": str(REPO), "PIPELINE_PROGRESS": "0"}
    args = [sys.executable, "-m", "pipeline", "status", "--store", str(store), "--json"]
    for s in sets:
        args += ["-s", s]
    subprocess.run(args, env=env, check=True, capture_output=True)  # warm the caches
    times, cpus = [], []
    for _ in range(repeat):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run(args, env=env, check=True, capture_output=True)
        times.append(time.perf_counter() - t)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return min(times), min(cpus)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=35000)
    ap.add_argument("--sequences", type=int, default=58)
    ap.add_argument("--dir", type=Path, default=None)
    a = ap.parse_args()
    from stages.kradar.identity import sequences_digest, sequences_identity

    with tempfile.TemporaryDirectory() as tmp:
        root = a.dir or Path(tmp) / "kradar"
        if not (root / "1").is_dir():
            t = time.perf_counter()
            make_tree(root, a.sequences, a.frames)
            print(f"stub tree: {time.perf_counter() - t:.1f} s to write", file=sys.stderr)
        cache = Path(tmp) / "store" / "cache" / "data.json"
        seqs = list(range(1, a.sequences + 1))
        t = time.perf_counter()
        ident = sequences_identity([root], seqs, cache)
        cold = time.perf_counter() - t
        n_files = sum(len(v or {}) for v in ident.values())
        t = time.perf_counter()
        sequences_identity([root], seqs, cache)
        warm = time.perf_counter() - t
        sequences_digest([root], seqs, cache)            # fills the per-sequence signatures
        t = time.perf_counter()
        sequences_digest([root], seqs, cache)
        digest = time.perf_counter() - t
        n_train = a.sequences - 12
        split = [f"ingest.split.train=[{','.join(map(str, seqs[:n_train]))}]",
                 f"ingest.split.val=[{','.join(map(str, seqs[n_train:n_train + 6]))}]",
                 f"ingest.split.test=[{','.join(map(str, seqs[n_train + 6:]))}]"]
        kradar = status_seconds(Path(tmp) / "store",
                                ["ingest.source=kradar", f"ingest.roots=[{root}]", *split])
        sim = status_seconds(Path(tmp) / "store2", [])
    print(f"files identified        : {n_files} in {a.sequences} sequences")
    print(f"identity, cold (reads)  : {cold:6.2f} s")
    print(f"identity, warm (stats)  : {warm:6.2f} s  ({warm / n_files * 1e6:.1f} us/file)")
    print(f"digest, warm (the key)  : {digest:6.2f} s  ({digest / n_files * 1e6:.1f} us/file)")
    print(f"status no-op, K-RADAR   : {kradar[0]:6.2f} s  (CPU {kradar[1]:.2f} s)")
    print(f"status no-op, demo (sim): {sim[0]:6.2f} s  (CPU {sim[1]:.2f} s)")
    print(json.dumps({"files": n_files, "cold_s": round(cold, 3), "warm_s": round(warm, 3),
                      "digest_warm_s": round(digest, 3),
                      "status_kradar_s": round(kradar[0], 3),
                      "status_kradar_cpu_s": round(kradar[1], 3),
                      "status_sim_s": round(sim[0], 3), "status_sim_cpu_s": round(sim[1], 3)}))


if __name__ == "__main__":
    main()
