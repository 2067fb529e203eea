"""The per-frame metric counts a `score` artifact keeps (`frame_stats.npz`, and
`head_frame_stats.npz` for its head), read back for paired comparisons: `pipeline table`'s
claims and `pipeline compare` pair two configurations on the frames both scored."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import PipelineError


def load(path: Path) -> dict[str, Any]:
    """{stats, columns, frame_id, seq, weather} as numpy arrays."""
    import numpy as np

    from stages.captioning.metrics import STATS

    with np.load(path) as z:
        out = {k: z[k] for k in z.files}
    if tuple(out["columns"].tolist()) != STATS:
        raise PipelineError(f"{path}: its columns {out['columns'].tolist()} are not this code's "
                            f"metric counts {list(STATS)}: rerun its `score` "
                            "(pipeline run --only score)")
    return out


def paired(x: dict[str, Any], y: dict[str, Any]):
    """(x's stats, y's stats, weather, seq) on the frames both scored, in x's order; None when
    they share none."""
    import numpy as np

    index = {f: i for i, f in enumerate(y["frame_id"].tolist())}
    rows = [(i, index[f]) for i, f in enumerate(x["frame_id"].tolist()) if f in index]
    if not rows:
        return None
    ia, ib = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
    return x["stats"][ia], y["stats"][ib], x["weather"][ia], x["seq"][ia]
