"""One optimizer step, as every training loop takes it (align, detect, finetune, lm_prior,
siglip_prior): the scheduled learning rate of each parameter group, zero_grad, backward, the
gradients' mean over data-parallel ranks, gradient-norm clipping, step.

Under bf16 autocast (stages.training.precision) only the forward runs in the autocast region;
the backward follows the forward's recorded dtypes, and PyTorch advises against running it
inside the region, so `step` refuses to. The learning rate is written just before
`optimizer.step()`, the only call that reads it, so where a loop sets it makes no difference to
the numbers."""
from __future__ import annotations

from collections.abc import Sequence


def step(opt, loss, params: Sequence, lrs: Sequence[float], *, ctx=None,
         clip: float | None = None) -> float:
    """Take one step of `opt` on `loss` (a scalar tensor) and return its value.

    `lrs`: the learning rate of each parameter group for this step (base × schedule factor);
    `ctx`: a `stages.training.ddp.DistContext` whose ranks average their gradients (None: one
    process); `clip`: the max gradient norm over `params` (None: no clipping)."""
    import torch

    if torch.is_autocast_enabled("cpu") or torch.is_autocast_enabled("cuda"):
        raise RuntimeError("training.optim.step: call it after the autocast region (the "
                           "forward and the loss go inside, the backward does not)")
    groups = opt.param_groups
    if len(lrs) != len(groups):
        raise ValueError(f"training.optim.step: {len(lrs)} learning rates for {len(groups)} "
                         f"parameter groups")
    for g, lr in zip(groups, lrs):
        g["lr"] = lr
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if ctx is not None:
        from stages.training import ddp

        ddp.average_gradients(list(params), ctx)
    if clip is not None:
        torch.nn.utils.clip_grad_norm_(params, clip)
    opt.step()
    return loss.item()
