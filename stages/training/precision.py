"""Mixed precision for the training and inference stages (decision 0201).

Each such stage has a `precision` key: `float32`, `bfloat16` (autocast: matmuls and convolutions
in bf16, weights, optimizer state and losses in fp32), or `auto`: bf16 where the hardware has
bf16 matrix units — a CPU with AMX-BF16 or AVX512-BF16, a CUDA GPU that supports bf16 — and fp32
elsewhere (an older laptop CPU would run bf16 emulated, slower than fp32).

`auto` resolves per machine, so the same stage key can run in either precision; the manifest
records the precision used (`precision_used`), as it records the device.
"""
from __future__ import annotations

import contextlib
import functools
from pathlib import Path

PRECISIONS = ("auto", "bfloat16", "float32")
CPU_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


@functools.cache
def cpu_has_bf16(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """True when the CPU advertises bf16 matrix/vector units (Linux /proc/cpuinfo flags)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:  # macOS, Windows, a container without /proc: assume none
        return False
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines()
                  if line.startswith("flags")), [])
    return any(f in flags for f in CPU_BF16_FLAGS)


def resolve(precision: str, device=None) -> str:
    """`auto` → `bfloat16` or `float32` for `device` (default: CPU); others are returned as is."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    if precision != "auto":
        return precision
    kind = getattr(device, "type", device) or "cpu"
    if kind == "cuda":
        import torch

        return "bfloat16" if torch.cuda.is_bf16_supported() else "float32"
    if kind == "cpu":
        return "bfloat16" if cpu_has_bf16() else "float32"
    return "float32"


def autocast(precision: str, device=None):
    """A context that runs its body in `precision` (resolved) on `device`'s type."""
    import torch

    kind = getattr(device, "type", device) or "cpu"
    if resolve(precision, device) == "bfloat16":
        return torch.autocast(kind, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def attention(precision: str, device=None) -> str:
    """The transformers attention kernel for a model run in `precision` (resolved) on `device`.

    "eager" (two batched matmuls and a softmax) under bf16 on a CPU: there torch's fused
    attention kernel runs slower in bf16 than in fp32, while the eager matmuls use the bf16
    units (decision 0238). "sdpa" (transformers' default) everywhere else."""
    kind = getattr(device, "type", device) or "cpu"
    return "eager" if kind == "cpu" and resolve(precision, device) == "bfloat16" else "sdpa"


def matmul_peak_gflops(dtype: str = "bfloat16", n: int = 1024, seconds: float = 0.5) -> float:
    """The machine's measured dense-matmul rate (GFLOP/s) in `dtype` with torch's threads: the
    peak a training benchmark's achieved rate is judged against (measure it in the same run)."""
    import time

    import torch

    a = torch.randn(n, n, dtype=getattr(torch, dtype))
    b = torch.randn(n, n, dtype=a.dtype)
    for _ in range(3):  # warm-up: kernel selection, page faults
        a @ b
    reps, t0 = 0, time.perf_counter()
    while reps < 3 or time.perf_counter() - t0 < seconds:
        a @ b
        reps += 1
    return 2 * n ** 3 * reps / (time.perf_counter() - t0) / 1e9
