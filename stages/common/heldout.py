"""Held-out weathers: a test weather (the paper's fog and light snow) is never trained on or
validated on. `ingest` calls `check` per sequence, so a config that breaks it stops there."""
from __future__ import annotations

from collections.abc import Sequence


class HeldOutWeatherError(ValueError):
    """A train or val sequence has a held-out weather; the message names it and the fix."""


def check(seq: int, split: str | None, weather: str, heldout: Sequence[str],
          source: str = "") -> None:
    """Raise HeldOutWeatherError if sequence `seq` of `split` (train/val) has a held-out
    weather; `source` (its description file) is named in the message."""
    if split in ("train", "val") and weather in heldout:
        where = f"{source}: " if source else ""
        raise HeldOutWeatherError(
            f"{where}sequence {seq} is in split.{split} but its weather is {weather!r}, one of "
            f"ingest.heldout_weathers {list(heldout)}: held-out weathers may only be tested on. "
            f"Move sequence {seq} to ingest.split.test, or remove {weather!r} from "
            "ingest.heldout_weathers")
