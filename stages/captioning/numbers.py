"""Numbers a generative model may spell out: "thirteen metres", "twenty-two", "minus nine"."""
from __future__ import annotations

import math
import re

_UNITS = {w: i for i, w in enumerate(
    "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen "
    "fifteen sixteen seventeen eighteen nineteen".split())}
_TENS = {w: 10 * (i + 2) for i, w in enumerate(
    "twenty thirty forty fifty sixty seventy eighty ninety".split())}
_WORD = r"(?:" + "|".join(sorted([*_UNITS, *_TENS, "hundred"], key=len, reverse=True)) + r")"
# A run of number words joined by spaces, hyphens or "and" ("one hundred and five").
_RUN_RE = re.compile(rf"\b{_WORD}(?:(?:\s+and\s+|[\s-]+){_WORD})*\b", re.IGNORECASE)
_MINUS_RE = re.compile(r"\bminus\s+(?=\d)", re.IGNORECASE)


def _run_value(run: str) -> int:
    total = 0
    for tok in re.split(r"[\s-]+", run.lower()):
        if tok == "and":
            continue
        if tok == "hundred":
            total = max(total, 1) * 100
        else:
            total += _UNITS.get(tok, 0) + _TENS.get(tok, 0)
    return total


def words_to_digits(text: str) -> str:
    """Replace spelled-out numbers by digits ("thirteen metres" -> "13 metres")."""
    text = _RUN_RE.sub(lambda m: str(_run_value(m.group(0))), text)
    return _MINUS_RE.sub("-", text.replace("\u2212", "-"))


_NUM_RE = re.compile(r"[-+]?\d+(?:\.\d+)?")


def to_float(value) -> float | None:
    """A finite float from a JSON value or a string like "13 m" / "thirteen"; else None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        try:
            out = float(value)
        except OverflowError:  # a JSON integer with hundreds of digits
            return None
    elif isinstance(value, str):
        try:
            out = float(value)  # the common case: a plain number
        except ValueError:
            m = _NUM_RE.search(words_to_digits(value[:200]))
            if m is None:
                return None
            out = float(m.group(0))
    else:
        return None
    return out if math.isfinite(out) else None


def to_count(value) -> int | None:
    """A plausible non-negative object count, else None."""
    f = to_float(value)
    if f is None or f < 0 or f > 1_000_000 or f != int(f):
        return None
    return int(f)
