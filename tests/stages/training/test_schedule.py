"""Learning-rate factors shared by the training stages."""
from __future__ import annotations

import math

from stages.training.schedule import warmup_capped_cosine, warmup_then_cosine


def test_warmup_then_cosine_ramps_then_decays_to_zero():
    f = [warmup_then_cosine(s, 100, 10) for s in range(100)]
    assert f[0] == 0.1 and f[9] == 1.0 and f[10] == 1.0
    assert all(a >= b for a, b in zip(f[10:], f[11:])) and f[-1] < 0.001


def test_warmup_capped_cosine_is_the_smaller_of_ramp_and_cosine():
    assert warmup_capped_cosine(0, 100, 10) == 0.1
    assert warmup_capped_cosine(4, 100, 10) == 0.5
    step = 60  # past the warm-up: the cosine over all 100 steps
    assert math.isclose(warmup_capped_cosine(step, 100, 10), 0.5 * (1 + math.cos(math.pi * 0.6)))
