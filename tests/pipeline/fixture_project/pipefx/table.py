"""The fixture stage table (`PIPELINE_STAGES=pipefx.table:TABLE`)."""
from __future__ import annotations

from pathlib import Path

from pydantic import Field

from pipeline.registry import StageSpec, StageTable, camel
from schemas.base import ContentFile, Outputs, Section


class IngestConfig(Section):
    sequences: list[int] = Field(default_factory=lambda: [1, 2, 3])
    frames: int = 3


class ProjectConfig(Section):
    scale: float = 1.0
    delay_s: float = 0.0   # per partition, so a test can kill the stage mid-way
    chunks: int = 1        # small files per partition (benchmarks: many stored chunks)


class CaptionsConfig(Section):
    top_k: int = 4
    format: str = "json"


class ScoreConfig(Section):
    predictions: ContentFile | None = None
    fail: bool = False


class FxConfig(Section):
    profile: str = "test"
    ingest: IngestConfig = Field(default_factory=IngestConfig)
    project: ProjectConfig = Field(default_factory=ProjectConfig)
    captions: CaptionsConfig = Field(default_factory=CaptionsConfig)
    score: ScoreConfig = Field(default_factory=ScoreConfig)


class IngestOutputs(Outputs):
    n_frames: int


class ProjectOutputs(Outputs):
    total: float


class CaptionsOutputs(Outputs):
    n_captions: int


class ScoreOutputs(Outputs):
    score: float


def outputs_model(stage: str) -> type:
    return globals()[f"{camel(stage)}Outputs"]


def _always(*names: str):
    return lambda cfg: names


TABLE = StageTable(
    stages=(
        StageSpec("ingest", "pipefx.ingest", _always()),
        StageSpec("project", "pipefx.project", _always("ingest"), partitioned=True),
        StageSpec("captions", "pipefx.captions", _always("ingest")),
        StageSpec("score", "pipefx.score", _always("project", "captions")),
    ),
    config_model=FxConfig,
    outputs_model=outputs_model,
    profile=str(Path(__file__).with_name("profile.yaml")),
)
