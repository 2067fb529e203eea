"""Progress of long stage work, on stderr so `--json` stdout stays clean.

Three modes, by `PIPELINE_PROGRESS` and whether stderr is a terminal:
* `bar` (a terminal, or PIPELINE_PROGRESS=1): a transient rich bar per loop;
* `lines` (stderr redirected — a cluster job, CI — and the variable unset): no bar frames at
  all, one line per loop when it ends, with its item count and time
  (`  project sequence 38: 597 in 41.2 s`), so a log file reads one line per partition and
  epoch;
* `off` (PIPELINE_PROGRESS=0, the tests): nothing.
Outside `bar` mode the libraries' own bars (transformers' "Loading weights", "Writing model
shards") are turned off too: in a log file they are carriage-return frames.
"""
from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def mode() -> str:
    env = os.environ.get("PIPELINE_PROGRESS")
    if env == "0":
        return "off"
    if env == "1":
        return "bar"
    return "bar" if _isatty() else "lines"


def _isatty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def enabled() -> bool:
    """Whether progress bars are drawn (the `bar` mode)."""
    return mode() == "bar"


def quiet_libraries() -> None:
    """Turn off library progress bars unless ours are drawn. Called at import (before a stage
    imports transformers lazily) and again by `track`, for a transformers imported earlier."""
    if enabled():
        return
    os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")   # read at import
    if "transformers" in sys.modules:
        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()


quiet_libraries()


def log(line: str) -> None:
    """One log line on stderr (flushed: a batch job's log shows it at once)."""
    print(line, file=sys.stderr, flush=True)


def track(items: Iterable[T], description: str, total: int | None = None,
          summary: bool = True) -> Iterator[T]:
    """Iterate with a rich progress bar on a terminal; with stderr redirected, one line with
    the count and time when the loop ends (`summary=False`: the caller logs its own)."""
    m = mode()
    if m == "off":
        yield from items
        return
    quiet_libraries()
    if m == "lines":
        t0, n = time.perf_counter(), 0
        for item in items:
            yield item
            n += 1
        if summary:
            log(f"  {description}: {n} in {time.perf_counter() - t0:.1f} s")
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    console = Console(file=sys.stderr)
    with Progress(TextColumn("  {task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), console=console, transient=True) as bar:
        task = bar.add_task(description, total=total)
        for item in items:
            yield item
            bar.advance(task)
