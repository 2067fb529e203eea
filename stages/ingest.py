"""`ingest` stage: index the frames of K-RADAR roots (or the simulator's tree) into
`frames.jsonl`, quarantining bad frames into `quarantine.jsonl`.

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

from stages.common.frames import FRAMES_FILE, read_frames  # noqa: F401 (the format's reader)
from stages.common.jsonl import write_jsonl

QUARANTINE_FILE = "quarantine.jsonl"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def run(cfg: IngestConfig, inputs: Mapping, out: Path, scratch: Path) -> dict:
    from stages.kradar import index_check, reader
    from stages.kradar.errors import KradarError, LayoutError
    from stages.kradar.geometry import geometry as get_geometry

    if cfg.source == "sim":
        sim = inputs["simulate"]
        roots = [sim.path / "tree"]
        geo_name = cfg.geometry or sim.outputs["geometry"]
    else:
        if not cfg.roots:
            raise ValueError("ingest.roots is empty: list the K-RADAR root folders "
                             "(e.g. -s ingest.roots=[/data/kradar]) or use ingest.source=sim")
        roots, geo_name = [Path(r) for r in cfg.roots], cfg.geometry or "full"
    geo = get_geometry(geo_name)
    found = reader.discover_sequences(roots)
    wanted = {s for split in (cfg.split.train, cfg.split.val, cfg.split.test) for s in split}
    index_check.check_roots(roots, found, wanted)
    missing = sorted(wanted - set(found))
    if missing:
        print(f"ingest: warning: sequences {missing} of the split config are in no root",
              file=sys.stderr)

    frames: list[dict] = []
    quarantine: list[dict] = []

    def bad(err: KradarError, frame_id: str | None) -> None:
        if cfg.on_bad_frame == "fail":
            raise type(err)(f"ingest stopped (on_bad_frame: fail): {err.reason}", err.file,
                            err.line) from None
        quarantine.append({"frame_id": frame_id, "file": err.file, "line": err.line,
                           "reason": err.reason, "kind": type(err).__name__})

    from stages.common.progress import track

    for seq in track(sorted(wanted & set(found)), "ingest sequences"):
        path = found[seq]
        try:
            sequence = reader.read_sequence(seq, path)
            calib = reader.read_calibration(path, dz=cfg.dz_m)
        except KradarError as e:  # a sequence-level file is broken: none of its frames is usable
            bad(e, None)
            continue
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
                _check_tesseract(files["tesseract"], geo.shape)
                _check_camera(files["camera"])
                objects = reader.radar_objects(frame, calib)
            except KradarError as e:
                bad(e, frame_id)
                continue
            seen.add(frame_id)
            frames.append({"frame_id": frame_id, "seq": seq, "split": cfg.split.of(seq),
                           "weather": sequence.weather, "road": sequence.road,
                           "time": sequence.time, "indices": frame.label.indices,
                           "files": {k: str(Path(v).resolve()) for k, v in files.items()},
                           "objects": objects})

    index_check.check_index(found, cfg.split.model_dump(), frames, quarantine, geo.name)
    write_jsonl(out / FRAMES_FILE, frames)
    write_jsonl(out / QUARANTINE_FILE, quarantine)
    if quarantine:
        kinds = ", ".join(f"{n} {k}" for k, n in Counter(q["kind"] for q in quarantine).items())
        print(f"ingest: quarantined {len(quarantine)} frame(s) of "
              f"{len(frames) + len(quarantine)} ({kinds}); details in {QUARANTINE_FILE}",
              file=sys.stderr)
    splits = Counter(f["split"] for f in frames)
    return {"n_frames": len(frames), "geometry": geo.name, "n_quarantined": len(quarantine),
            "splits": {s: splits.get(s, 0) for s in ("train", "val", "test")},
            "sequences": sorted({f["seq"] for f in frames}), "missing_sequences": missing}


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

