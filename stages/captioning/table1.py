"""The paper's Table I rows, rendered once for every table that shows them: the score stage's
report.md (one model beside its prior, with CIs) and `pipeline table`'s table1.md (one column per
configuration, the best in bold)."""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

# (label, scores.json key, digits, higher is better) in the order of the paper's Table I.
ROWS = (("Class F1", "f1", 3, True), ("Precision", "precision", 3, True),
        ("Recall", "recall", 3, True), ("Range MAE (m)", "range_mae", 1, False),
        ("Bearing acc.", "bearing_acc", 3, True), ("Azimuth MAE (°)", "azimuth_mae", 1, False),
        ("Hallucination", "hallucination", 3, False),
        # beyond the paper: localisation on the pairs that are the same object (decision 0212)
        ("Near pairs (share)", "near_share", 3, True),
        ("Range MAE, near pairs (m)", "near_range_mae", 1, False),
        ("Azimuth MAE, near pairs (°)", "near_azimuth_mae", 1, False))


def fmt(v: Any, digits: int) -> str:
    return "—" if v is None else f"{v:.{digits}f}"


def ci_text(interval: Sequence[float | None] | None, digits: int) -> str:
    """' [lo, hi]', or '' without a (complete) interval."""
    if not interval or None in interval:
        return ""
    return f" [{interval[0]:.{digits}f}, {interval[1]:.{digits}f}]"


def best(values: Sequence[Any], digits: int, higher: bool) -> set[int]:
    """Indices of the best value (ties at the shown precision all win); none for < 2 values."""
    shown = {i: round(v, digits) for i, v in enumerate(values) if v is not None}
    if len(shown) < 2:
        return set()
    target = max(shown.values()) if higher else min(shown.values())
    return {i for i, v in shown.items() if v == target}


def metric_rows(models: Sequence[Mapping[str, Any]], priors: Sequence[Mapping[str, Any]] = (),
                cis: Sequence[Mapping[str, Any]] | None = None) -> list[str]:
    """One markdown row per Table I metric: the `models`' overall metrics (the best in bold when
    there are several; each with its CI from `cis`, if given), then the `priors`' (never bold:
    a floor, not a contender)."""
    lines = []
    for label, key, digits, higher in ROWS:
        values = [m.get(key) for m in models]
        top = best(values, digits, higher)
        cells = [(f"**{fmt(v, digits)}**" if i in top else fmt(v, digits))
                 + (ci_text(cis[i].get(key), digits) if cis else "")
                 for i, v in enumerate(values)]
        cells += [fmt(p.get(key), digits) for p in priors]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines
