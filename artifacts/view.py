"""The read-only view of a committed artifact that stages receive as input."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Artifact:
    """A committed (immutable) artifact.

    `manifest` is the parsed manifest.json; `outputs` is the stage-specific part of it.
    Partitioned stages store each partition under `path / "parts" / <name>`.
    """

    stage: str
    key: str
    path: Path
    manifest: dict[str, Any] = field(default_factory=dict)
    # Where root-relative data paths in this artifact resolve (e.g. ingest's frames.jsonl):
    # set by the consumer's runner from its own config and store, never stored in the artifact.
    roots: tuple[Path, ...] = ()

    @property
    def outputs(self) -> dict[str, Any]:
        return self.manifest.get("outputs", {})

    @property
    def parts(self) -> list[str]:
        """Partition names, in manifest order (empty for unpartitioned stages)."""
        return list(self.manifest.get("partitions", {}))

    def part(self, name: str) -> Path:
        if name not in self.manifest.get("partitions", {}):
            raise KeyError(f"artifact {self.stage}/{self.key[:12]} has no partition {name!r}")
        return self.path / "parts" / name

    def file(self, rel: str) -> Path:
        """Path of a stored file, refusing anything that escapes the artifact directory."""
        p = (self.path / rel).resolve()
        if not p.is_relative_to(self.path.resolve()):
            raise ValueError(f"{rel!r} escapes artifact {self.stage}/{self.key[:12]}")
        return p
