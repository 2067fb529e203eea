"""A tree shaped like the full K-RADAR release, for scale tests of `ingest` (bench/ingest_scale.py).

    python bench/kradar_tree.py ROOT [--sequences 58] [--frames 35000] [--seed 0]

58 sequence folders, ≈ 35k frames: real label files (header line + 0–12 object lines of
K-RADAR's classes, kradar-format.md §4), description and calibration files, and *stub* sensor
files that pass ingest's cheap checks but hold no data: a tesseract is a 128-byte MAT header and
a miCOMPRESSED element whose zlib stream starts with the (64, 256, 37, 107) double `arrDREA`
header (≈ 0.2 KB instead of 275 MB); a camera image is the PNG signature and one IHDR chunk.
Sequences of Table II get the paper's frame counts; the others share the rest of `--frames`.
Deterministic in the seed. Label text is the one thing ingest fully parses, so it is real.
"""
from __future__ import annotations

import argparse
import random
import struct
import sys
import zlib
from pathlib import Path

TABLE_II_FRAMES = {1: 597, 2: 462, 3: 597, 4: 588, 6: 594, 8: 567, 9: 833, 11: 1195, 14: 595,
                   21: 597, 28: 597, 47: 266, 5: 597, 7: 595, 23: 598, 18: 594, 38: 597,
                   42: 598, 46: 598}
CLASSES = ("Sedan", "Bus or Truck", "Motorcycle", "Bicycle", "Pedestrian", "Pedestrian Group",
           "Bicycle Group")
ROADS = ("urban", "highway", "alleyway", "mountain", "university", "countryside")
WEATHERS = ("normal", "overcast", "fog", "rain", "sleet", "lightsnow", "heavysnow")
SHAPE = (64, 256, 37, 107)   # (Doppler, range, elevation, azimuth), K-RADAR's tesseract


def stub_tesseract(shape: tuple[int, ...] = SHAPE) -> bytes:
    """A MAT level-5 file whose `arrDREA` header is complete and whose data is absent: the
    compressed stream is cut right after the matrix header (a sync flush, no final block)."""
    name = b"arrDREA"
    dims = struct.pack(f"<{len(shape)}i", *shape)
    n = 8
    for s in shape:
        n *= s
    pad = lambda b: b + bytes((-len(b)) % 8)  # noqa: E731
    sub = (struct.pack("<IIII", 6, 8, 6, 0) + struct.pack("<II", 5, len(dims)) + pad(dims)
           + struct.pack("<II", 1, len(name)) + pad(name) + struct.pack("<II", 9, n))
    matrix_head = struct.pack("<II", 14, len(sub) + n) + sub
    z = zlib.compressobj(1)
    packed = z.compress(matrix_head + bytes(64)) + z.flush(zlib.Z_SYNC_FLUSH)
    text = b"MATLAB 5.0 MAT-file, Platform: GLNXA64, stub for bench/kradar_tree.py"
    header = text.ljust(116, b" ") + bytes(8) + struct.pack("<H", 0x0100) + b"IM"
    return header + struct.pack("<II", 15, len(packed)) + packed


def stub_png(width: int = 2560, height: int = 720) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + chunk + struct.pack(">I", zlib.crc32(chunk[4:]))


def frame_counts(n_sequences: int, n_frames: int) -> dict[int, int]:
    seqs = list(range(1, n_sequences + 1))
    fixed = {s: TABLE_II_FRAMES[s] for s in seqs if s in TABLE_II_FRAMES}
    rest = [s for s in seqs if s not in fixed]
    left = max(0, n_frames - sum(fixed.values()))
    counts = dict(fixed)
    for i, s in enumerate(rest):
        counts[s] = left // len(rest) + (i < left % len(rest))
    return dict(sorted(counts.items()))


def label_text(rng: random.Random, idx: int, lidar: int, ts: float) -> str:
    head = (f"* idx(tesseract_os2-64_cam-front_os1-128_cam-lrr)={idx:05d}_{lidar:05d}_{idx:05d}_"
            f"{lidar + 1:05d}_{idx:05d}, timestamp={ts:.9f}")
    lines = [head]
    for k in range(rng.randint(0, 12)):
        x, y = rng.uniform(2, 110), rng.uniform(-40, 40)
        lines.append(f"*, {k}, -1, {rng.choice(CLASSES)}, {x:.6f}, {y:.6f}, "
                     f"{rng.uniform(-1, 1):.6f}, {rng.uniform(-3.14, 3.14):.6f}, "
                     f"{rng.uniform(0.3, 6):.6f}, {rng.uniform(0.3, 1.5):.6f}, "
                     f"{rng.uniform(0.5, 2):.6f}")
    return "\n".join(lines)


def make_tree(root: Path, n_sequences: int = 58, n_frames: int = 35_000, seed: int = 0) -> dict:
    """Write the tree under `root`; returns {"sequences", "frames", "bytes"}."""
    rng = random.Random(seed)
    mat, png = stub_tesseract(), stub_png()
    total_bytes, total_frames = 0, 0
    for seq, count in frame_counts(n_sequences, n_frames).items():
        d = root / str(seq)
        for sub in ("info_label", "radar_tesseract", "cam-front", "info_calib"):
            (d / sub).mkdir(parents=True, exist_ok=True)
        (d / "description.txt").write_text(
            f"{rng.choice(ROADS)},{rng.choice(('day', 'night'))},{rng.choice(WEATHERS)}")
        (d / "info_calib" / "calib_radar_lidar.txt").write_text(
            f"frame difference,x,y\n0,{rng.uniform(-3, -2):.6f},{rng.uniform(0, 0.5):.6f}")
        ts = 1.6e9 + seq * 1e4
        for i in range(count):
            idx = 1 + 5 * i
            text = label_text(rng, idx, idx, ts + i * 0.1)
            (d / "info_label" / f"{idx:05d}_{idx:05d}.txt").write_text(text)
            (d / "radar_tesseract" / f"tesseract_{idx:05d}.mat").write_bytes(mat)
            (d / "cam-front" / f"cam-front_{idx:05d}.png").write_bytes(png)
            total_bytes += len(text) + len(mat) + len(png)
        total_frames += count
    return {"sequences": n_sequences, "frames": total_frames, "bytes": total_bytes}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", type=Path)
    ap.add_argument("--sequences", type=int, default=58)
    ap.add_argument("--frames", type=int, default=35_000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    print(make_tree(a.root, a.sequences, a.frames, a.seed), file=sys.stderr)


if __name__ == "__main__":
    main()
