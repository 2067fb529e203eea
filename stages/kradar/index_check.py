"""Empty is an error: the checks `ingest` runs on the frame index it built, so an empty root, a
root where every frame is quarantined, or a split sequence without one usable frame stops at
`ingest`, naming the cause, instead of surfacing stages later as a shape or a NaN.

Pure functions over ingest's lists (frame records, quarantine records); each raises an
`EmptyIndexError` (a ValueError) whose message names the root or sequence, what was found, the
commonest quarantine reasons and, where tesseracts have another geometry's shape, the setting
that would read them.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

SPLITS = ("train", "val", "test")


class EmptyIndexError(ValueError):
    """The index (or a split sequence of it) has no usable frame."""


def check_roots(roots: Sequence[Path], found: Mapping[int, Path], wanted: Iterable[int]) -> None:
    """Right after discovery: some root holds sequences, and some of them are in the split."""
    where = ", ".join(str(r) for r in roots)
    if not found:
        raise EmptyIndexError(
            f"ingest: no K-RADAR sequence under {where} (expected numbered sequence folders, "
            f"e.g. <root>/1/info_label/*.txt); check ingest.roots")
    wanted = sorted(set(wanted))
    if not set(wanted) & set(found):
        raise EmptyIndexError(
            f"ingest: none of the split's sequences {wanted} is under {where} (found "
            f"{sorted(found)}); check ingest.split or ingest.roots")


def _reasons(quarantined: Sequence[dict], n: int = 2) -> str:
    top = Counter(q.get("reason", "?") for q in quarantined).most_common(n)
    return "; ".join(f"{c}x {r}" for r, c in top)


def geometry_hint(quarantined: Sequence[dict], geometry: str) -> str:
    """' (hint: ...)' when a quarantined tesseract has the shape of another known geometry."""
    from .geometry import geometry_for_shape
    from .matfile import inspect_arrdrea

    for q in quarantined:
        if q.get("kind") != "MatFileError" or not q.get("file"):
            continue
        try:
            dims = inspect_arrdrea(q["file"]).dims
        except (OSError, ValueError):
            continue
        other = geometry_for_shape(tuple(dims))
        if other is not None and other.name != geometry:
            return (f" (hint: the tesseracts have the '{other.name}' geometry's shape {tuple(dims)},"
                    f" not '{geometry}': set ingest.geometry={other.name})")
    return ""


def _under(q: dict, path: Path) -> bool:
    f = q.get("file")
    return bool(f) and Path(f).is_relative_to(path)


def check_sequence(seq: int, split: str, path: Path, n_frames: int,
                   quarantined: Sequence[dict], geometry: str) -> None:
    """A sequence the split lists must give at least one usable frame."""
    if n_frames:
        return
    if not quarantined:
        raise EmptyIndexError(f"ingest: sequence {seq} (split {split}) at {path} has no frame: "
                              f"no label files in {path / 'info_label'}")
    raise EmptyIndexError(
        f"ingest: sequence {seq} (split {split}) at {path} has no usable frame: all "
        f"{len(quarantined)} quarantined ({_reasons(quarantined)})"
        f"{geometry_hint(quarantined, geometry)}")


def check_index(found: Mapping[int, Path], splits: Mapping[str, Sequence[int]],
                frames: Sequence[dict], quarantine: Sequence[dict], geometry: str) -> None:
    """After indexing: not every frame quarantined, each split sequence found in a root has a
    usable frame, and each split that lists sequences has frames (`splits`: split -> sequences)."""
    indexed = {s: split for split in SPLITS for s in splits.get(split, ()) if s in found}
    if not frames:
        if quarantine:
            raise EmptyIndexError(
                f"ingest: every frame was quarantined ({len(quarantine)} of {len(quarantine)}: "
                f"{_reasons(quarantine)}){geometry_hint(quarantine, geometry)}")
        raise EmptyIndexError(f"ingest: no frame in sequences {sorted(indexed)}: no label files "
                              f"under {', '.join(str(found[s]) for s in sorted(indexed))}")
    per_seq = Counter(f["seq"] for f in frames)
    for seq, split in sorted(indexed.items()):
        mine = [q for q in quarantine if _under(q, found[seq])]
        check_sequence(seq, split, found[seq], per_seq.get(seq, 0), mine, geometry)
    for split in SPLITS:
        listed = list(splits.get(split, ()))
        if listed and not any(s in found for s in listed):
            raise EmptyIndexError(f"ingest: split {split} lists sequences {listed}, none of "
                                  f"which is under the roots (found {sorted(found)}); check "
                                  f"ingest.split.{split} or ingest.roots")
