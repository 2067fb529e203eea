"""Reading a K-RADAR tree (kradar-format.md): sequences, conditions, calibration, frames,
labels converted to the radar frame, and the front camera.

One reader serves the real dataset and the simulator's trees. Conversions happen here, once:
LiDAR frame -> radar frame by the calibration offsets (dz from configuration, it is not in the
file), half sizes -> full lengths, and azimuth -> physical (atan2(y, x), positive left).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import LabelError, LayoutError
from .labels import Label, parse_label

ROADS = ("urban", "highway", "countryside", "alleyway", "parkinglots", "shoulder", "mountain",
         "university")
TIMES = ("day", "night")
WEATHERS = ("normal", "overcast", "fog", "rain", "sleet", "lightsnow", "heavysnow")

DEFAULT_DZ_M = 0.7  # radar above LiDAR; configuration, not in the calibration file (§5)


@dataclass(frozen=True)
class Sequence:
    seq: int
    path: Path
    road: str
    time: str
    weather: str


@dataclass(frozen=True)
class Calibration:
    frame_difference: int  # radar index = LiDAR index + frame difference
    dx: float
    dy: float
    dz: float


@dataclass(frozen=True)
class Frame:
    seq: int
    label_path: Path
    label: Label

    @property
    def radar_idx(self) -> str:
        return self.label.indices["tesseract"]

    @property
    def frame_id(self) -> str:
        return f"{self.seq}/{self.radar_idx}"


def discover_sequences(roots: list[Path | str]) -> dict[int, Path]:
    """Sequence id -> folder over several roots (plain unpadded integer folder names)."""
    found: dict[int, Path] = {}
    for root in map(Path, roots):
        if not root.is_dir():
            raise LayoutError("K-RADAR root is not a directory", str(root))
        for child in sorted(root.iterdir()):
            if not (child.is_dir() and child.name.isdigit() and child.name == str(int(child.name))):
                continue
            seq = int(child.name)
            if seq in found:
                raise LayoutError(f"sequence {seq} found twice: {found[seq]} and {child}",
                                  str(root))
            found[seq] = child
    return dict(sorted(found.items()))


def read_sequence(seq: int, path: Path) -> Sequence:
    desc = path / "description.txt"
    try:
        fields = [f.strip() for f in desc.read_text(encoding="utf-8").strip().split(",")]
    except OSError as e:
        raise LayoutError(f"cannot read ({e.strerror})", str(desc)) from None
    if len(fields) != 3:
        raise LayoutError(f"expected 'road,time,weather', got {','.join(fields)!r}", str(desc), 1)
    road, time, weather = fields
    for value, allowed, what in ((road, ROADS, "road"), (time, TIMES, "time"),
                                 (weather, WEATHERS, "weather")):
        if value not in allowed:
            raise LayoutError(f"unknown {what} {value!r} (expected one of {', '.join(allowed)})",
                              str(desc), 1)
    return Sequence(seq, path, road, time, weather)


def read_calibration(path: Path, dz: float = DEFAULT_DZ_M) -> Calibration:
    """`info_calib/calib_radar_lidar.txt`: 'frame difference,x,y' then '<int>,<dx>,<dy>'."""
    calib = path / "info_calib" / "calib_radar_lidar.txt"
    try:
        lines = [ln.strip() for ln in calib.read_text(encoding="utf-8").splitlines() if ln.strip()]
    except OSError as e:
        raise LayoutError(f"cannot read ({e.strerror})", str(calib)) from None
    if len(lines) < 2:
        raise LayoutError("expected a header line and a values line", str(calib))
    try:
        fd, dx, dy = lines[1].split(",")
        return Calibration(int(fd), float(dx), float(dy), dz)
    except ValueError:
        raise LayoutError(f"expected '<int>,<dx>,<dy>', got {lines[1]!r}", str(calib), 2) from None


def label_paths(path: Path) -> list[Path]:
    return sorted((path / "info_label").glob("*_*.txt"))


def read_frame(seq: int, label_path: Path) -> Frame:
    """Parse one label file; its header names the radar, LiDAR and camera frames."""
    label = parse_label(label_path)
    radar, lidar = label_path.stem.split("_", 1)
    if (radar, lidar) != (label.indices["tesseract"], label.indices["os2-64"]):
        raise LabelError(f"file name {radar}_{lidar} does not match the header indices "
                         f"{label.indices['tesseract']}_{label.indices['os2-64']}",
                         str(label_path), 1)
    return Frame(seq, label_path, label)


def frame_files(seq_path: Path, frame: Frame) -> dict[str, Path]:
    """Source files of a frame, matched through the label header."""
    idx = frame.label.indices
    return {"tesseract": seq_path / "radar_tesseract" / f"tesseract_{idx['tesseract']}.mat",
            "camera": seq_path / "cam-front" / f"cam-front_{idx['cam-front']}.png",
            "label": frame.label_path}


def radar_objects(frame: Frame, calib: Calibration) -> list[dict]:
    """Objects in the radar frame (x forward, y left, z up), full lengths, physical azimuth."""
    out = []
    for o in frame.label.objects:
        x, y, z = o.x + calib.dx, o.y + calib.dy, o.z + calib.dz
        out.append({"class": o.cls, "x": x, "y": y, "z": z,
                    "l": 2 * o.half_l, "w": 2 * o.half_w, "h": 2 * o.half_h,
                    "heading_deg": o.heading_deg, "range_m": math.hypot(x, y),
                    "azimuth_deg": math.degrees(math.atan2(y, x))})
    return out


def load_front_camera(path: Path | str) -> np.ndarray:
    """The front camera: the LEFT half of the side-by-side stereo PNG, (H, W, 3) uint8."""
    from PIL import Image

    path = Path(path)
    try:
        with Image.open(path) as im:
            rgb = np.asarray(im.convert("RGB"))
    except (OSError, SyntaxError) as e:
        raise LayoutError(f"cannot read camera image ({e})", str(path)) from None
    return rgb[:, : rgb.shape[1] // 2]
