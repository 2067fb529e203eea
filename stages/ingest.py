"""`ingest` stage: index the frames of K-RADAR roots (or the simulator's tree) into
`frames.jsonl`, quarantining bad frames into `quarantine.jsonl`, one partition per sequence
(`parts/<seq>/`), so a new or edited sequence re-indexes only itself. Its key covers the
content of the files it reads (stages/kradar/identity.py), not the roots' paths.

Per frame it parses the label (every version), matches the sensors through the label header,
converts objects to the radar frame and checks the source files *cheaply*: the tesseract's MAT
header (variable, class, shape, declared size against the file size) and the camera's PNG
signature. A full inflate is `project`'s job; a frame that fails there is reported there.
"""
from __future__ import annotations

import sys
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

from schemas.ingest import IngestConfig

from stages.common import heldout
from stages.common.frames import FRAMES_FILE, read_frames  # noqa: F401 (the format's reader)
from stages.common.jsonl import write_jsonl
from typing import Annotated, NotRequired, TypedDict
from stages.common.inputs import Reads
from artifacts.view import Artifact


class Inputs(TypedDict):
    """The typed view of what `ingest` reads (stages/common/inputs.py); the simulated tree with
    `ingest.source: sim`, else `ingest.roots`."""
    simulate: NotRequired[Annotated[Artifact, Reads("train", "val", "test")]]

QUARANTINE_FILE = "quarantine.jsonl"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _roots(cfg: IngestConfig, inputs: Inputs) -> tuple[list[Path], str]:
    """(roots, geometry name): the simulate artifact's `parts/` (each partition is a sequence
    folder) or the configured K-RADAR roots."""
    if cfg.source == "sim":
        sim = inputs["simulate"]
        return [sim.path / "parts"], cfg.geometry or sim.outputs["geometry"]
    if not cfg.roots:
        raise ValueError("ingest.roots is empty: list the K-RADAR root folders "
                         "(e.g. -s ingest.roots=[/data/kradar]) or use ingest.source=sim")
    return [Path(r) for r in cfg.roots], cfg.geometry or "full"


def _wanted(cfg: IngestConfig) -> set[int]:
    return {s for split in (cfg.split.train, cfg.split.val, cfg.split.test) for s in split}


def partitions(cfg: IngestConfig, inputs: Inputs) -> dict[str, str]:
    """One partition per split sequence found in the roots (docs/store.md §1.3)."""
    from stages.kradar import index_check, reader

    roots, _ = _roots(cfg, inputs)
    found = reader.discover_sequences(roots)
    index_check.check_roots(roots, found, _wanted(cfg))
    return {str(seq): "" for seq in sorted(_wanted(cfg) & set(found))}


def run_partition(cfg: IngestConfig, inputs: Inputs, name: str, out: Path,
                  scratch: Path) -> dict:
    """`frames.jsonl` and `quarantine.jsonl` of one sequence; file paths in them are relative
    to the root the sequence was found in, which each consumer resolves (Artifact.roots)."""
    from stages.kradar import reader
    from stages.kradar.errors import KradarError, LayoutError
    from stages.kradar.geometry import geometry as get_geometry

    roots, geo_name = _roots(cfg, inputs)
    geo = get_geometry(geo_name)
    seq = int(name)
    path = reader.discover_sequences(roots)[seq]
    root = path.parent

    frames: list[dict] = []
    quarantine: list[dict] = []

    def bad(err: KradarError, frame_id: str | None) -> None:
        if cfg.on_bad_frame == "fail":
            raise type(err)(f"ingest stopped (on_bad_frame: fail): {err.reason}", err.file,
                            err.line) from None
        quarantine.append({"frame_id": frame_id, "file": _relative(err.file, root),
                           "line": err.line, "reason": err.reason, "kind": type(err).__name__})

    def index() -> None:
        try:
            sequence = reader.read_sequence(seq, path)
            calib = reader.read_calibration(path, dz=cfg.dz_m)
        except KradarError as e:  # a sequence-level file is broken: none of its frames is usable
            bad(e, None)
            return
        heldout.check(seq, cfg.split.of(seq), sequence.weather, cfg.heldout_weathers,
                      str(path / "description.txt"))
        seen: set[str] = set()
        for label_path in reader.label_paths(path):
            frame_id = None
            try:
                frame = reader.read_frame(seq, label_path)
                frame_id = frame.frame_id
                if frame_id in seen:
                    raise LayoutError(f"a second label for radar frame {frame.radar_idx}",
                                      str(label_path), 1)
                files = reader.frame_files(path, frame)
                objects = reader.radar_objects(frame, calib)
            except KradarError as e:
                bad(e, frame_id)
                continue
            # A bad sensor file leaves the frame in the index, flagged: its labels still count
            # at test time (scored as a frame without that sensor) and training masks it
            # (decision 0160).
            faults = sensor_faults(files, geo.shape, lambda e: bad(e, frame_id))
            seen.add(frame_id)
            frames.append({"frame_id": frame_id, "seq": seq, "split": cfg.split.of(seq),
                           "weather": sequence.weather, "road": sequence.road,
                           "time": sequence.time, "indices": frame.label.indices,
                           "files": {k: _relative(v, root) for k, v in files.items()},
                           "objects": objects, **({"faults": faults} if faults else {})})

    index()
    write_jsonl(out / FRAMES_FILE, frames)
    write_jsonl(out / QUARANTINE_FILE, quarantine)
    faulty = Counter(sensor for f in frames for sensor in f.get("faults", {}))
    return {"seq": seq, "split": cfg.split.of(seq), "n_frames": len(frames),
            "quarantined": dict(Counter(q["kind"] for q in quarantine)),
            "sensor_faults": dict(faulty), "n_kept_faulty": sum(bool(f.get("faults"))
                                                              for f in frames)}


def finalize(cfg: IngestConfig, inputs: Inputs, parts: Mapping[str, tuple[Path, dict]],
             out: Path) -> dict:
    from stages.common.jsonl import read_jsonl
    from stages.kradar import index_check, reader
    from stages.kradar.geometry import geometry as get_geometry

    roots, geo_name = _roots(cfg, inputs)
    # Empty is an error (stages/kradar/index_check.py), judged on the whole index.
    found = reader.discover_sequences(roots)
    frames, quarantine = [], []
    for name, (d, _) in parts.items():
        root = found[int(name)].parent
        frames += [rec for _, rec in read_jsonl(d / FRAMES_FILE, ("seq",))]
        quarantine += [{**q, "file": str(root / q["file"]) if q.get("file") else q.get("file")}
                       for _, q in read_jsonl(d / QUARANTINE_FILE, ())]
    # a frame kept with a bad tesseract is no usable radar frame (all NaN downstream)
    with_radar = [f for f in frames if "tesseract" not in f.get("faults", {})]
    index_check.check_index(found, cfg.split.model_dump(), with_radar, quarantine,
                            get_geometry(geo_name).name)
    summaries = [s for _, s in parts.values()]
    missing = sorted(_wanted(cfg) - {s["seq"] for s in summaries})
    if missing:
        print(f"ingest: warning: sequences {missing} of the split config are in no root",
              file=sys.stderr)
    kinds: Counter = Counter()
    faulty: Counter = Counter()
    for s in summaries:
        kinds.update(s["quarantined"])
        faulty.update(s.get("sensor_faults", {}))
    n_frames, n_bad = sum(s["n_frames"] for s in summaries), sum(kinds.values())
    kept = sum(s.get("n_kept_faulty", 0) for s in summaries)
    if n_bad:
        print(f"ingest: quarantined {n_bad} frame(s) of {n_frames + n_bad - sum(faulty.values())} "
              f"({', '.join(f'{n} {k}' for k, n in kinds.items())}); {kept} of them kept with a "
              f"bad sensor file, masked downstream; details in parts/<seq>/{QUARANTINE_FILE}",
              file=sys.stderr)
    splits = Counter()
    for s in summaries:
        splits[s["split"]] += s["n_frames"]
    return {"n_frames": n_frames, "geometry": get_geometry(geo_name).name, "n_quarantined": n_bad,
            "splits": {s: splits.get(s, 0) for s in ("train", "val", "test")},
            "sequences": sorted(s["seq"] for s in summaries if s["n_frames"]),
            "missing_sequences": missing,
            "sensor_faults": {s: faulty.get(s, 0) for s in ("tesseract", "camera")}}


def sensor_faults(files: Mapping[str, Path], shape: tuple[int, ...], report) -> dict[str, str]:
    """{"tesseract"|"camera": reason} for the frame's sensor files that fail the cheap checks;
    each failure also goes to `report` (the quarantine, or the on_bad_frame: fail error)."""
    from stages.kradar.errors import KradarError

    faults = {}
    for sensor, check in (("tesseract", lambda p: _check_tesseract(p, shape)),
                          ("camera", _check_camera)):
        try:
            check(files[sensor])
        except KradarError as e:
            report(e)
            faults[sensor] = e.reason
    return faults


def _relative(path: str | Path | None, root: Path) -> str | None:
    """A source file's path relative to its K-RADAR root (portable: docs/store.md §1.4)."""
    if path is None:
        return None
    try:
        return Path(path).relative_to(root).as_posix()
    except ValueError:
        return str(path)


def _check_tesseract(path: Path, shape: tuple[int, ...]) -> None:
    from stages.kradar.errors import MatFileError
    from stages.kradar.matfile import inspect_arrdrea

    if not path.is_file():
        raise MatFileError("tesseract file is missing", str(path))
    inspect_arrdrea(path, expected_shape=shape)


def _check_camera(path: Path) -> None:
    from stages.kradar.errors import LayoutError

    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError:
        raise LayoutError("front camera image is missing", str(path)) from None
    if head != _PNG_SIGNATURE:
        raise LayoutError("front camera image is not a PNG", str(path))

