"""`align` stage: Stage 1 radar-to-SigLIP alignment."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import (AzimuthDeg, BatchSize, Decay, Epochs, Fraction, LearningRate, Outputs, Precision, Procs,
                   RangeM, Section, Seed, Steps, Workers)


class AlignConfig(Section):
    pool: Literal["avg", "xattn"] = "avg"  # avg: teacher.grid tokens; xattn: one query per token
    output_norm: Literal["layernorm", "none"] = "layernorm"
    # ResNet-18 layer4 stride; 16/8 dilate layer4 (and layer3). auto: 32 (the paper's network)
    # where its layer4 map has the token grid's cells on each axis, else 16 or 8 (decision 0201)
    output_stride: Literal["auto", 32, 16, 8] = "auto"
    precision: Precision = "auto"  # bf16 autocast where the CPU/GPU has bf16 units (decision 0201)
    epochs: Epochs = 2  # demo: 48 extra sequences give 300 steps (decision 0068)
    batch_size: BatchSize = 16
    lr: LearningRate = 1e-3
    weight_decay: Decay = 0.01
    warmup_frac: Fraction = 0.05  # linear warm-up share of all steps, then cosine decay to 0
    seed: Seed = 0
    nproc: Procs = 1  # > 1: data-parallel under torchrun (gloo on CPU)
    workers: Workers = 0  # DataLoader worker processes per training process
    checkpoint_every: Steps = 50  # steps between checkpoints in scratch (and every epoch end)
    # > 0: add this weight x a per-token position loss (each token: is an object in its cell,
    # and the nearest one's azimuth and range; decision 0230); 0: the paper's Stage 1
    position_weight: float = Field(0.0, ge=0, le=100)
    fov_max_range_m: RangeM = 80.0  # field of view for the probes' object counts (design §5)
    fov_max_abs_azimuth_deg: AzimuthDeg = 53.0


class AlignOutputs(Outputs):
    # val_loss_initial, val_loss_final, val_loss_mean_baseline, probe_count_rmse,
    # probe_count_rmse_mean_baseline, probe_bus_truck_acc, token_norm_projector,
    # token_norm_embedding (null unless vlm.path names a real VLM; decode reports the demo LM's),
    # and a few more
    metrics: dict[str, float | None]
    excluded_frames: dict[str, int] = {}   # per split: masked for unreadable radar/camera data
    output_stride: int = 32           # what `output_stride` resolved to for the input shape
    precision_used: str = "float32"   # what `precision` resolved to on the machine that ran it
    channels: int
    n_tokens: int
    hidden_size: int
    steps: int
