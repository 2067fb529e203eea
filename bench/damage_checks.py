"""What finding damage costs (decision 0150), each against its reference in the same run:

* a Zarr frame read through `zarr_io.open_group` (a missing chunk raises) vs zarr's own
  `LocalStore` (a missing chunk reads as the fill value), per frame, best of --repeat;
* `Store.check_files` (one stat per manifest file, what a stage runs before reading its
  inputs) over an artifact of --files files, vs `verify` re-hashing the same files (CPU time).

    python bench/damage_checks.py [--frames 200] [--files 35000] [--repeat 5]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def zarr_reads(base: Path, frames: int, repeat: int) -> tuple[float, float]:
    import zarr

    from stages.kradar import zarr_io

    radar = zarr_io.create_radar(base, [f"1/{i}" for i in range(frames)], list("abcde"),
                                 np.arange(64.0), np.arange(27.0))  # demo geometry, 5 channels
    radar[:] = np.random.default_rng(0).random((frames, 5, 64, 27), np.float32)
    openers = {"plain": lambda: zarr.open_group(str(base / "radar.zarr"), mode="r"),
               "strict": lambda: zarr_io.open_group(base / "radar.zarr")}
    best = {k: float("inf") for k in openers}
    for _ in range(repeat):
        for name, opener in openers.items():  # interleaved: both see the same machine load
            array = opener()["radar"]
            t = time.perf_counter()
            for i in range(frames):
                array[i]
            best[name] = min(best[name], (time.perf_counter() - t) / frames)
    return best["plain"], best["strict"]


def stat_check(base: Path, n: int, repeat: int) -> tuple[float, float]:
    from artifacts.digest import digest_tree
    from artifacts.store import Store
    from artifacts.view import Artifact

    out = base / "art"
    for i in range(n):
        d = out / "parts" / str(i // 1000)
        d.mkdir(parents=True, exist_ok=True)
        (d / f"c{i}").write_bytes(b"x" * 64)
    art = Artifact("project", "0" * 64, out, {"files": digest_tree(out)})
    store = Store(base / "store")
    best_stat = float("inf")
    for _ in range(repeat):
        t = time.process_time()  # CPU (user + system) time: robust to a shared machine's load
        store.check_files(art)
        best_stat = min(best_stat, time.process_time() - t)
    t = time.process_time()
    digest_tree(out)
    return best_stat, time.process_time() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--files", type=int, default=35_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        plain, strict = zarr_reads(Path(tmp), args.frames, args.repeat)
        print(f"zarr frame read (demo geometry): plain LocalStore {plain * 1e6:.0f} us, "
              f"strict (missing chunk raises) {strict * 1e6:.0f} us, ratio {strict / plain:.2f}")
        stat_s, hash_s = stat_check(Path(tmp), args.files, args.repeat)
        print(f"check_files over {args.files} files: {stat_s:.3f} s CPU "
              f"({stat_s / args.files * 1e6:.1f} us a file); re-hashing them (verify): "
              f"{hash_s:.3f} s CPU, {hash_s / stat_s:.0f}x")


if __name__ == "__main__":
    main()
