"""Encoder tokens for Stage 2, and the swap test's substituted inputs.

The swap test is the paper's: "substituting zeros or random noise for the radar tensor". The
substitution is at the encoder's *input* (the standardised radar tensor, or the camera image of
the camera baseline); the frozen encoder and the trained projector then run as usual (decision
0083). Inputs are standardised (radar: per channel over the train split; camera: [-1, 1]), so
zeros are the mean input and N(0, 1) noise has the inputs' scale.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

from stages.common.progress import track

ENCODE_BATCH = 32
SUBSTITUTES = ("zeros", "noise")


def cached_tokens(cache: Path, source: Callable[[], tuple], label: str,
                  precision: str = "float32") -> Path:
    """`encode` of a frozen front end over its frames, computed once into `cache` (Stage 2
    reads the same tokens every epoch). `source()` gives (encoder, frames); it runs only when
    the cache is missing, so a resumed stage loads neither."""
    if cache.is_file():
        return cache
    from stages.training.checkpoint import save_tensors_atomic

    encoder, frames = source()
    tokens = encode(encoder, frames, label, precision=precision)
    cache.parent.mkdir(parents=True, exist_ok=True)
    save_tensors_atomic(cache, {"tokens": tokens})
    return cache


def encode(encoder, frames: Sequence, label: str, substitute: str | None = None,
           seed: int = 0, batch_size: int = ENCODE_BATCH, precision: str = "float32"):
    """Tokens (N, T, D) of `frames` (a data set of input tensors) through `encoder` in eval mode.

    `substitute` = "zeros" / "noise" replaces every input tensor by zeros / by seeded N(0, 1)
    noise of the same shape (the frames are then not read at all). `precision` (resolved or
    `auto`) runs the encoder under bf16 autocast; the tokens are returned in fp32."""
    import torch

    from stages.training.precision import autocast

    if substitute not in (None, *SUBSTITUTES):
        raise ValueError(f"unknown swap-test substitute {substitute!r}: expected one of "
                         f"{SUBSTITUTES}")
    n = len(frames)
    if n == 0:
        raise ValueError(f"{label}: no frames to encode")
    shape = tuple(frames[0].shape)
    gen = torch.Generator().manual_seed(seed)
    dev = next(encoder.parameters()).device
    was_training = encoder.training
    encoder.eval()
    tokens = []
    with torch.no_grad():
        for start in track(range(0, n, batch_size), label, total=math.ceil(n / batch_size)):
            b = min(batch_size, n - start)
            if substitute == "zeros":
                x = torch.zeros((b, *shape))
            elif substitute == "noise":
                x = torch.randn((b, *shape), generator=gen)
            else:
                x = torch.stack([frames[i] for i in range(start, start + b)])
            with autocast(precision, dev):
                tokens.append(encoder(x.to(dev)).float().cpu())
    encoder.train(was_training)
    return torch.cat(tokens)
