"""Data-parallel training helpers: torchrun launch, rank/world discovery, gradient averaging and
a BatchNorm synchronised over gloo.

Why not `DistributedDataParallel` + `SyncBatchNorm`: torch's SyncBatchNorm refuses CPU tensors,
and a home-made synchronised BatchNorm issues collectives inside forward/backward that would
interleave with DDP's asynchronous gradient buckets on the same gloo group. Averaging all
gradients in one flat all-reduce after `backward()` is the same algorithm (DDP's) without that
hazard, and keeps 1-process and N-process runs numerically equivalent on the same global batch.
"""
from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world: int = 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_from_env() -> DistContext:
    """Join the process group torchrun set up (gloo); a plain process is rank 0 of 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return DistContext()
    if not dist.is_initialized():
        dist.init_process_group("gloo")
    return DistContext(dist.get_rank(), dist.get_world_size())


def shutdown() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def barrier(ctx: DistContext) -> None:
    if ctx.world > 1:
        dist.barrier()


def average_gradients(params: list[nn.Parameter], ctx: DistContext) -> None:
    """Mean of each gradient over ranks, in one flat all-reduce."""
    if ctx.world == 1:
        return
    grads = [p.grad for p in params if p.grad is not None]
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    flat /= ctx.world
    offset = 0
    for g in grads:
        g.copy_(flat[offset:offset + g.numel()].view_as(g))
        offset += g.numel()


def mean_over_ranks(values: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """The mean of `values` (no gradient) over ranks; `values` itself in one process."""
    if ctx.world == 1:
        return values
    out = values.detach().clone()
    dist.all_reduce(out)
    return out / ctx.world


class GlooSyncBatchNorm(nn.BatchNorm2d):
    """BatchNorm2d whose training statistics are over the global batch of all ranks.

    Per-channel sum, sum of squares and count are all-reduced with the autograd-aware
    `torch.distributed.nn.functional.all_reduce`, so gradients flow through the global mean and
    variance exactly as in a single process holding the whole batch.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and dist.is_initialized() and dist.get_world_size() > 1):
            return super().forward(x)
        import warnings

        from torch.distributed.nn.functional import all_reduce  # autograd-aware

        count = torch.full((1,), x.numel() / x.shape[1], dtype=x.dtype)
        with warnings.catch_warnings():  # deprecated, but its replacement has no autograd
            warnings.simplefilter("ignore", FutureWarning)
            stats = all_reduce(torch.cat([x.sum((0, 2, 3)), (x * x).sum((0, 2, 3)), count]))
        c = x.shape[1]
        n = stats[2 * c]
        mean = stats[:c] / n
        var = (stats[c:2 * c] / n - mean * mean).clamp_min(0.0)
        with torch.no_grad():
            m = self.momentum
            self.running_mean.mul_(1 - m).add_(mean.detach(), alpha=m)
            self.running_var.mul_(1 - m).add_(var.detach() * (n / (n - 1)), alpha=m)
            self.num_batches_tracked += 1
        y = (x - mean[None, :, None, None]) * torch.rsqrt(var + self.eps)[None, :, None, None]
        return y * self.weight[None, :, None, None] + self.bias[None, :, None, None]


def convert_batchnorm(module: nn.Module) -> nn.Module:
    """Swap every BatchNorm2d for a GlooSyncBatchNorm sharing its parameters and buffers (the
    state-dict keys stay the same, so checkpoints are interchangeable)."""
    for name, child in module.named_children():
        if type(child) is nn.BatchNorm2d:
            sync = GlooSyncBatchNorm(child.num_features, child.eps, child.momentum,
                                     child.affine, child.track_running_stats)
            sync.load_state_dict(child.state_dict())
            setattr(module, name, sync)
        else:
            convert_batchnorm(child)
    return module


def launch(nproc: int, module: str, args: list[str], cwd: Path | None = None) -> None:
    """Run `python -m <module> <args>` in `nproc` processes under torchrun (one host)."""
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("OMP_NUM_THREADS", "1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
           f"--nproc_per_node={nproc}", "-m", module, *args]
    proc = subprocess.run(cmd, cwd=cwd or root, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"{nproc}-process training failed (exit {proc.returncode}): "
                           f"{' '.join(cmd)}")
