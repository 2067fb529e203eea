"""K-RADAR label files (`info_label/RRRRR_LLLLL.txt`), every version of kradar-format.md §4.

Line 1 is the header that matches the sensors' frames; each object line is `*`-led, fields
separated by ", ", coordinates in the os2-64 LiDAR frame, sizes as HALF lengths, heading in
degrees. The versions differ only in the fields before the class, so the class is always the
8th field from the end and the version never has to be guessed from the folder name:

    v1.0        *, obj idx, track id, class, x, y, z, heading, l/2, w/2, h/2   (11)
    v1.0 short  *, id, class, ...                                               (10)
    v1.1        *, avail, idx, prev idx, class, ...                             (12)
    v2.0        *, track id, class, ...  (header and first object may share a line)
    v2.1        *, avail, track id, class, ...                                  (11)

Lines starting with `#` are 2-D boxes and are skipped.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from .errors import LabelError

CLASSES = ("Sedan", "Bus or Truck", "Motorcycle", "Bicycle", "Bicycle Group", "Pedestrian",
           "Pedestrian Group")
SENSORS = ("tesseract", "os2-64", "cam-front", "os1-128", "cam-lrr")
VERSIONS = ("v1.0", "v1.0-short", "v1.1", "v2.0", "v2.0-oneline", "v2.1")

_HEADER = re.compile(
    r"^\*\s*idx\(tesseract_os2-64_cam-front_os1-128_cam-lrr\)="
    r"(\d{5})_(\d{5})_(\d{5})_(\d{5})_(\d{5})"
    r"\s*,\s*timestamp=\s*([0-9.eE+-]+)\s*")
_OBJECT_START = re.compile(r"\*,")


@dataclass(frozen=True)
class LabelObject:
    """One labelled object as stored: LiDAR frame, half sizes."""

    cls: str
    x: float
    y: float
    z: float
    heading_deg: float
    half_l: float
    half_w: float
    half_h: float
    line: int          # 1-based line of the file it came from
    avail: str | None = None


@dataclass(frozen=True)
class Label:
    indices: dict[str, str]   # sensor -> 5-digit index, copied as strings
    timestamp: str
    objects: list[LabelObject]


def parse_label(path: Path | str) -> Label:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise LabelError(f"not UTF-8 text ({e.reason})", str(path)) from None
    except OSError as e:
        raise LabelError(f"cannot read ({e.strerror or e})", str(path)) from None
    lines = text.splitlines()
    if not lines:
        raise LabelError("empty label file", str(path), 1)
    m = _HEADER.match(lines[0])
    if not m:
        raise LabelError("line 1 is not a K-RADAR label header "
                         "'* idx(tesseract_os2-64_cam-front_os1-128_cam-lrr)=..., timestamp=...'",
                         str(path), 1)
    indices = dict(zip(SENSORS, m.groups()[:5]))
    # v2.0 quirk: the first object may follow the header on line 1.
    segments = [(1, lines[0][m.end():])] + [(i, ln) for i, ln in enumerate(lines[1:], start=2)]
    objects = []
    for lineno, content in segments:
        content = content.strip()
        if not content or content.startswith("#"):
            continue
        starts = [s.start() for s in _OBJECT_START.finditer(content)]
        if not starts or starts[0] != 0:
            raise LabelError(f"expected an object line starting with '*,', got {content[:40]!r}",
                             str(path), lineno)
        for a, b in zip(starts, starts[1:] + [len(content)]):
            objects.append(_parse_object(content[a:b].strip().rstrip(","), path, lineno))
    return Label(indices, m.group(6), objects)


def _parse_object(text: str, path: Path, lineno: int) -> LabelObject:
    fields = [f.strip() for f in text.split(",")]
    if len(fields) not in (10, 11, 12):
        raise LabelError(f"object line has {len(fields)} fields, expected 10, 11 or 12",
                         str(path), lineno)
    cls = fields[-8]
    if cls not in CLASSES:
        raise LabelError(f"unknown class {cls!r} (expected one of {', '.join(CLASSES)})",
                         str(path), lineno)
    try:
        x, y, z, heading, hl, hw, hh = (float(v) for v in fields[-7:])
    except ValueError:
        raise LabelError(f"non-numeric box field in {fields[-7:]}", str(path), lineno) from None
    avail = fields[1] if fields[1] in ("R", "L", "L1") else None
    return LabelObject(cls, x, y, z, heading, hl, hw, hh, lineno, avail)


def format_label(indices: dict[str, str], timestamp: str, objects: list[dict], *,
                 version: str = "v1.0", two_d_lines: bool = False) -> str:
    """Render a label file. `objects`: dicts with class, x, y, z, heading_deg, l, w, h (FULL
    lengths, LiDAR frame), optional track_id / new. No trailing newline, as the real files."""
    if version not in VERSIONS:
        raise ValueError(f"unknown label version {version!r} (expected one of {VERSIONS})")
    header = ("* idx(tesseract_os2-64_cam-front_os1-128_cam-lrr)="
              + "_".join(indices[s] for s in SENSORS) + f", timestamp={timestamp}")
    rows = []
    for i, o in enumerate(objects):
        track = int(o.get("track_id", i))
        box = [repr(float(o[k])) for k in ("x", "y", "z", "heading_deg")]
        box += [repr(float(o[k]) / 2) for k in ("l", "w", "h")]
        lead = {"v1.0": [str(i), str(-1 if o.get("new") else track)],
                "v1.0-short": [str(i)],
                "v1.1": ["R", str(i), str(-1 if o.get("new") else i)],
                "v2.0": [str(track)], "v2.0-oneline": [str(track)],
                "v2.1": ["R", str(track)]}[version]
        rows.append(", ".join(["*", *lead, o["class"], *box]))
        if two_d_lines:
            rows.append(f"# 2D, {i}, {o['class']}, 100, 200, 150, 260")
    if version == "v2.0-oneline" and rows:
        return header + rows[0] + "".join("\n" + r for r in rows[1:])
    return "\n".join([header, *rows])
