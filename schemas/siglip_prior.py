"""`siglip_prior` stage (demo profile only): the small SigLIP vision tower pretrained on a broad
corpus of random simulated camera scenes, standing in for the paper's pretrained SigLIP teacher
as `lm_prior` stands in for pretrained Qwen (decision 0067)."""
from __future__ import annotations

from pydantic import Field, PositiveInt

from .base import Outputs, Section
from .teacher import SiglipDemoConfig


class SiglipPriorConfig(Section):
    enabled: bool = True
    corpus_size: PositiveInt = 4000   # random scenes rendered for pretraining (none from the dataset)
    holdout: int = Field(400, ge=1)   # of them, held out for the validation loss
    epochs: PositiveInt = 3
    batch_size: PositiveInt = 64
    lr: float = 2e-3
    weight_decay: float = 0.05
    # Weight of the two-view term: patch tokens of one scene under two looks (road, light,
    # weather) are pulled together; 0 renders one view and drops the term.
    invariance: float = Field(0.1, ge=0)
    seed: int = 0
    workers: PositiveInt = 2          # rendering processes; the corpus does not depend on it
    fov_max_range_m: float = 80.0     # the objects a caption counts (as captions/align)
    fov_max_abs_azimuth_deg: float = 53.0
    vision: SiglipDemoConfig = Field(default_factory=SiglipDemoConfig)


class SiglipPriorOutputs(Outputs):
    n_scenes: int
    views: int = 1
    n_targets: int
    n_params: int = 0
    mean_objects_per_scene: float = 0.0
    metrics: dict[str, float] = {}
