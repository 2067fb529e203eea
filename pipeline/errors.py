"""User-facing errors: the CLI prints their message (no traceback) and exits with code 1."""
from __future__ import annotations


class PipelineError(Exception):
    """An error whose message alone tells the user what is wrong and where."""


class ConfigError(PipelineError):
    """Invalid config: the message names the file/line or override and the key."""
