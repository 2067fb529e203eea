"""Per-token position targets for Stage 1's optional position loss (`align.position_weight`,
decision 0230): which of the pooled radar tokens cover an object, and where the nearest such
object is.

A token of the `avg` pool covers a block of layer4 cells, and a layer4 cell covers `stride`
× `stride` input bins. Each object in the captions' field of view falls in one token. Per token
the target is [an object is there (0/1), the nearest one's azimuth / 53°, its range / 80 m]
(zeros where none is): an absolute position, so a token's content says where its object is
without the LM knowing which token it reads.
"""
from __future__ import annotations

import math

AZIMUTH_SCALE_DEG, RANGE_SCALE_M = 53.0, 80.0


def pooled_index(cell: int, cells: int, tokens: int) -> int:
    """The adaptive-pool output index along one axis that layer4 cell `cell` of `cells` falls in
    (the token its centre falls in; a map smaller than the grid repeats each cell over several
    tokens: the first of them)."""
    if cells < tokens:
        return min(tokens - 1, -(-cell * tokens // cells))
    return min(tokens - 1, int(math.floor((cell + 0.5) * tokens / cells)))


def token_targets(objects: list[dict], axes: tuple, stride: int, grid: tuple[int, int],
                  max_range_m: float, max_abs_azimuth_deg: float) -> list[list[float]]:
    """(rows·cols) × [present, azimuth / 53°, range / 80 m] for one frame, row-major as the
    tokens (range rows × azimuth columns). `axes`: the input bins' (range_m, azimuth_deg)."""
    import numpy as np

    r_axis, a_axis = (np.asarray(a, np.float64) for a in axes)
    rows, cols = grid
    h4, w4 = -(-len(r_axis) // stride), -(-len(a_axis) // stride)
    out = [[0.0, 0.0, 0.0] for _ in range(rows * cols)]
    nearest = [math.inf] * (rows * cols)
    for o in objects:
        rng, az = float(o["range_m"]), float(o["azimuth_deg"])
        if rng > max_range_m or abs(az) > max_abs_azimuth_deg:
            continue
        ri, ai = int(np.abs(r_axis - rng).argmin()), int(np.abs(a_axis - az).argmin())
        t = (pooled_index(ri // stride, h4, rows) * cols
             + pooled_index(ai // stride, w4, cols))
        if rng < nearest[t]:
            nearest[t] = rng
            out[t] = [1.0, az / AZIMUTH_SCALE_DEG, rng / RANGE_SCALE_M]
    return out


def position_loss(pred, target):
    """Binary cross-entropy on `present` over every token, plus the L1 of (azimuth, range) over
    the tokens that hold an object. pred, target: (B, T, 3); pred[..., 0] a logit."""
    import torch.nn.functional as F

    present = target[..., 0]
    bce = F.binary_cross_entropy_with_logits(pred[..., 0], present)
    l1 = ((pred[..., 1:] - target[..., 1:]).abs().sum(-1) * present).sum()
    return bce + l1 / present.sum().clamp_min(1.0)
