"""The root config: one section per stage (design.md §3)."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from .align import AlignConfig
from .base import Section
from .captions import CaptionsConfig
from .decode import DecodeConfig
from .detect import DetectConfig
from .detect_predict import DetectPredictConfig
from .finetune import FinetuneConfig
from .ingest import IngestConfig
from .lm_prior import LmPriorConfig
from .project import ProjectConfig
from .score import ScoreConfig
from .siglip_prior import SiglipPriorConfig
from .simulate import SimulateConfig
from .teacher import TeacherConfig
from .vlm import VlmConfig


class PipelineConfig(Section):
    profile: Literal["demo", "paper", "test"] = "demo"
    vlm: VlmConfig = Field(default_factory=VlmConfig)
    simulate: SimulateConfig = Field(default_factory=SimulateConfig)
    ingest: IngestConfig = Field(default_factory=IngestConfig)
    project: ProjectConfig = Field(default_factory=ProjectConfig)
    captions: CaptionsConfig = Field(default_factory=CaptionsConfig)
    siglip_prior: SiglipPriorConfig = Field(default_factory=SiglipPriorConfig)
    teacher: TeacherConfig = Field(default_factory=TeacherConfig)
    align: AlignConfig = Field(default_factory=AlignConfig)
    detect: DetectConfig = Field(default_factory=DetectConfig)
    detect_predict: DetectPredictConfig = Field(default_factory=DetectPredictConfig)
    lm_prior: LmPriorConfig = Field(default_factory=LmPriorConfig)
    finetune: FinetuneConfig = Field(default_factory=FinetuneConfig)
    decode: DecodeConfig = Field(default_factory=DecodeConfig)
    score: ScoreConfig = Field(default_factory=ScoreConfig)

    @model_validator(mode="after")
    def _detections_need_the_head(self) -> "PipelineConfig":
        if self.finetune.reads_head and not self.detect.enabled:
            raise ValueError("finetune.encoder=radar_detections reads the detect stage's head, "
                             "which detect.enabled=false turns off: set detect.enabled=true "
                             "(or another finetune.encoder)")
        return self
