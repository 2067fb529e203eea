"""Error types of the K-RADAR layer. All are ValueErrors whose message names the file (and
line, where there is one), so a stage can quarantine or report them without a traceback."""
from __future__ import annotations


class KradarError(ValueError):
    """Bad K-RADAR input. `file`, `line` and `reason` are kept for quarantine records."""

    def __init__(self, reason: str, file: str | None = None, line: int | None = None):
        self.reason, self.file, self.line = reason, file, line
        where = f"{file}:{line}: " if file and line else (f"{file}: " if file else "")
        super().__init__(where + reason)


class MatFileError(KradarError):
    """A tesseract MAT file that cannot be read as the expected `arrDREA`."""


class LabelError(KradarError):
    """A malformed label file or line, or an unknown class."""


class LayoutError(KradarError):
    """A missing or malformed sequence-level file (description, calibration, folders)."""
