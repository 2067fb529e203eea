"""The stage registry: names, order, modules, config sections and inputs.

Static on purpose: `pipeline status` must compute every recipe key without importing a stage
module (and so without importing torch). Stage modules are imported only to run them.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from schemas.config import PipelineConfig


@dataclass(frozen=True)
class StageSpec:
    name: str
    module: str                     # e.g. "stages.project"
    inputs: Callable[[PipelineConfig], tuple[str, ...]]
    partitioned: bool = False       # commits one partition (sequence) at a time
    enabled: Callable[[PipelineConfig], bool] = lambda cfg: True
    extra_sections: tuple[str, ...] = ()  # other config sections it reads (passed as kwargs)

    @property
    def section(self) -> str:
        """The stage's own config section (same name as the stage)."""
        return self.name

    @property
    def sections(self) -> tuple[str, ...]:
        """Every config section in the stage's recipe key."""
        return (self.name, *self.extra_sections)


def _always(*names: str) -> Callable[[PipelineConfig], tuple[str, ...]]:
    return lambda cfg: names


def _lm_prior_enabled(cfg: PipelineConfig) -> bool:
    # A pretrained VLM from a local path needs no text-only prior (paper profile).
    return cfg.lm_prior.enabled and cfg.vlm.path is None


def _with_lm_prior(*names: str) -> Callable[[PipelineConfig], tuple[str, ...]]:
    return lambda cfg: names + (("lm_prior",) if _lm_prior_enabled(cfg) else ())


def _siglip_prior_enabled(cfg: PipelineConfig) -> bool:
    # A pretrained SigLIP from a local path needs no demo stand-in (paper profile).
    return cfg.siglip_prior.enabled and cfg.teacher.model_path is None


def _teacher_inputs(cfg: PipelineConfig) -> tuple[str, ...]:
    return ("ingest",) + (("siglip_prior",) if _siglip_prior_enabled(cfg) else ())


def _ingest_inputs(cfg: PipelineConfig) -> tuple[str, ...]:
    return ("simulate",) if cfg.ingest.source == "sim" else ()


def _score_inputs(cfg: PipelineConfig) -> tuple[str, ...]:
    return ("ingest", "project", "captions") + (() if cfg.score.predictions else ("decode",))


STAGES: tuple[StageSpec, ...] = (
    StageSpec("simulate", "stages.simulate", _always(),
              enabled=lambda cfg: cfg.ingest.source == "sim"),
    StageSpec("ingest", "stages.ingest", _ingest_inputs),
    StageSpec("project", "stages.project", _always("ingest"), partitioned=True),
    StageSpec("captions", "stages.captions", _always("ingest")),
    StageSpec("lm_prior", "stages.lm_prior", _always("captions"), enabled=_lm_prior_enabled,
              extra_sections=("vlm",)),
    StageSpec("siglip_prior", "stages.siglip_prior", _always("ingest"),
              enabled=_siglip_prior_enabled),
    StageSpec("teacher", "stages.teacher", _teacher_inputs, partitioned=True),
    StageSpec("align", "stages.align", _with_lm_prior("ingest", "project", "teacher"),
              extra_sections=("vlm",)),
    StageSpec("finetune", "stages.finetune",
              _with_lm_prior("ingest", "project", "captions", "align"), extra_sections=("vlm",)),
    StageSpec("decode", "stages.decode",
              _with_lm_prior("ingest", "project", "captions", "align", "finetune"),
              extra_sections=("vlm",)),
    StageSpec("score", "stages.score", _score_inputs),
)


# -- stage tables ------------------------------------------------------------------------------
# The runner works on a StageTable, not on STAGES directly, so tests and benchmarks can run the
# real runner over fixture stages (`PIPELINE_STAGES=module:attr` in a subprocess).

def camel(stage: str) -> str:
    """'lm_prior' -> 'LmPrior'."""
    return "".join(part.capitalize() for part in stage.split("_"))


def default_outputs_model(stage: str) -> type:
    """The `outputs` model of a stage, by convention `schemas.<stage>.<CamelStage>Outputs`."""
    from importlib import import_module

    return getattr(import_module(f"schemas.{stage}"), f"{camel(stage)}Outputs")


@dataclass(frozen=True)
class StageTable:
    stages: tuple[StageSpec, ...]
    config_model: type = PipelineConfig
    outputs_model: Callable[[str], type] = default_outputs_model
    profile: str | None = None  # default YAML profile; None: pipeline/profiles/demo.yaml

    def spec(self, name: str) -> StageSpec:
        for s in self.stages:
            if s.name == name:
                return s
        raise KeyError(name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.stages)


DEFAULT_TABLE = StageTable(STAGES)


def load_table(ref: str | None = None) -> StageTable:
    """The stage table named by `ref` or $PIPELINE_STAGES ('module:attr'), else the default.

    `attr` may be a StageTable or a tuple of StageSpec (then the default config model).
    """
    import os
    from importlib import import_module

    ref = ref or os.environ.get("PIPELINE_STAGES")
    if not ref:
        return DEFAULT_TABLE
    module, _, attr = ref.partition(":")
    obj = getattr(import_module(module), attr or "TABLE")
    return obj if isinstance(obj, StageTable) else StageTable(tuple(obj))
