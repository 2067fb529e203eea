"""Learning-rate factors shared by the training stages (multiply the base learning rate)."""
from __future__ import annotations

import math


def warmup_then_cosine(step: int, total: int, warmup: int) -> float:
    """Linear warm-up over `warmup` steps, then cosine decay to 0 at `total` (align)."""
    if step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return 0.5 * (1.0 + math.cos(math.pi * progress))


def warmup_capped_cosine(step: int, total: int, warmup: int) -> float:
    """The smaller of a linear warm-up and a cosine decay over all `total` steps (lm_prior,
    siglip_prior, finetune): the cosine starts at step 0, the warm-up only caps it."""
    return min((step + 1) / warmup, 0.5 * (1 + math.cos(math.pi * step / total)))
