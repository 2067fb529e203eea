"""stages.training.optim.step: the same numbers as the loop every training stage used to spell
out (lr per group, zero_grad, backward, clip, step), and it refuses to run inside autocast."""
from __future__ import annotations

import pytest
import torch

from stages.training import optim
from stages.training.schedule import warmup_then_cosine


def _model_and_opt():
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(6, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))
    groups = [{"params": list(model[0].parameters()), "lr": 1e-2},
              {"params": list(model[2].parameters()), "lr": 3e-3}]
    return model, torch.optim.AdamW(groups, weight_decay=0.01)


def _losses(take_step, steps=6):
    model, opt = _model_and_opt()
    params = list(model.parameters())
    gen = torch.Generator().manual_seed(1)
    out = []
    for step in range(steps):
        x, y = torch.randn(5, 6, generator=gen), torch.randn(5, 1, generator=gen)
        factor = warmup_then_cosine(step, steps, 2)
        with torch.autocast("cpu", dtype=torch.bfloat16):   # forward under autocast, as align
            pred = model(x)
        loss = ((pred.float() - y) ** 2).mean() * 100       # large enough to be clipped
        out.append(take_step(opt, loss, params, [1e-2 * factor, 3e-3 * factor]))
    return out, [p.detach().clone() for p in params]


def _by_hand(opt, loss, params, lrs):
    for g, lr in zip(opt.param_groups, lrs):
        g["lr"] = lr
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(params, 0.5)
    opt.step()
    return loss.item()


def test_the_helper_takes_the_loops_steps_exactly():
    old, old_params = _losses(_by_hand)
    new, new_params = _losses(lambda o, lo, p, lrs: optim.step(o, lo, p, lrs, clip=0.5))
    assert new == old                                    # bit-identical losses
    assert all(torch.equal(a, b) for a, b in zip(old_params, new_params))
    unclipped, _ = _losses(lambda o, lo, p, lrs: optim.step(o, lo, p, lrs))
    assert unclipped[0] == old[0] and unclipped[1:] != old[1:]   # clipping acted


def test_it_refuses_inside_autocast_and_checks_the_groups():
    model, opt = _model_and_opt()
    params = list(model.parameters())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss = model(torch.randn(2, 6)).float().mean()
        with pytest.raises(RuntimeError, match="after the autocast region"):
            optim.step(opt, loss, params, [1e-3, 1e-3])
    with pytest.raises(ValueError, match="1 learning rates for 2 parameter groups"):
        optim.step(opt, loss, params, [1e-3])
