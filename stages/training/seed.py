"""Seeding for reproducible CPU training."""
from __future__ import annotations

import random


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch, and ask torch for deterministic kernels.

    `warn_only`: an op without a deterministic implementation warns instead of failing the run
    (on CPU the ops these models use are deterministic).
    """
    import numpy as np
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
