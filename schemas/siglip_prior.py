"""`siglip_prior` stage (demo profile only): the small SigLIP vision tower pretrained on a broad
corpus of random simulated camera scenes, standing in for the paper's pretrained SigLIP teacher
as `lm_prior` stands in for pretrained Qwen (decision 0067)."""
from __future__ import annotations

from pydantic import Field, field_validator

from .base import (AzimuthDeg, BatchSize, Count, Decay, Epochs, LearningRate, Outputs, Precision,
                   Procs, RangeM, Section, Seed, holdout_below_corpus)
from .teacher import SiglipDemoConfig


class SiglipPriorConfig(Section):
    enabled: bool = True
    corpus_size: Count = 4000   # random scenes rendered for pretraining (none from the dataset)
    holdout: Count = 400   # of them, held out for the validation loss
    epochs: Epochs = 3
    batch_size: BatchSize = 64
    precision: Precision = "float32"  # auto: bf16 where the CPU has it; not measured to pay (0201)
    lr: LearningRate = 2e-3
    weight_decay: Decay = 0.05
    # Weight of the two-view term: patch tokens of one scene under two looks (road, light,
    # weather) are pulled together; 0 renders one view and drops the term.
    invariance: Decay = 0.1
    seed: Seed = 0
    workers: Procs = 2  # rendering processes; the corpus does not depend on it
    fov_max_range_m: RangeM = 80.0  # the objects a caption counts (as captions/align)
    fov_max_abs_azimuth_deg: AzimuthDeg = 53.0
    vision: SiglipDemoConfig = Field(default_factory=SiglipDemoConfig)

    _holdout_fits = field_validator("holdout")(holdout_below_corpus)


class SiglipPriorOutputs(Outputs):
    n_scenes: int
    views: int = 1
    n_targets: int
    n_params: int = 0
    mean_objects_per_scene: float = 0.0
    metrics: dict[str, float] = {}
