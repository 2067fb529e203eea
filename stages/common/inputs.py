"""Typed views of a stage's inputs: each stage module declares `class Inputs(TypedDict)`, the
upstream artifacts its `run` (or `partitions`, ...) receives, optional ones `NotRequired`, and
for a per-sequence input the splits whose partitions it reads (`Reads`). The runner hands a
stage exactly that view (docs/store.md §1.3); tests/pipeline/test_stage_inputs.py checks each
declaration against the registry for every profile, and that a stage names no other input."""
from __future__ import annotations

import typing
from dataclasses import dataclass
from typing import Any

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class Reads:
    """The splits of a per-sequence input whose partitions the stage may read."""
    splits: tuple[str, ...]

    def __init__(self, *splits: str) -> None:
        unknown = set(splits) - set(SPLITS)
        if unknown:
            raise ValueError(f"Reads: unknown split(s) {sorted(unknown)} (expected {SPLITS})")
        object.__setattr__(self, "splits", tuple(splits))


@dataclass(frozen=True)
class Declared:
    name: str
    required: bool
    reads: tuple[str, ...] | None    # None: not a per-sequence read declaration


def declared_inputs(inputs_type: Any) -> dict[str, Declared]:
    """name -> Declared of an `Inputs` TypedDict."""
    hints = typing.get_type_hints(inputs_type, include_extras=True)
    out = {}
    for name, hint in hints.items():
        # Under `from __future__ import annotations` Python 3.11 cannot see NotRequired when it
        # builds __required_keys__; the evaluated hint still carries it.
        required = name in inputs_type.__required_keys__
        if typing.get_origin(hint) in (typing.NotRequired, typing.Required):
            required = typing.get_origin(hint) is typing.Required
            hint = typing.get_args(hint)[0]
        reads = next((m.splits for m in getattr(hint, "__metadata__", ()) if isinstance(m, Reads)),
                     None)
        out[name] = Declared(name, required, reads)
    return out
