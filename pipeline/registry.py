"""The stage registry: names, order, modules, config sections and inputs.

Static on purpose: `pipeline status` must compute every recipe key without importing a stage
module (and so without importing torch). Stage modules are imported only to run them.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.config import PipelineConfig

SPLITS = ("train", "val", "test")
TRAIN_VAL = ("train", "val")


def _all_splits(cfg: Any) -> tuple[str, ...]:
    return SPLITS


@dataclass(frozen=True)
class StageSpec:
    name: str
    module: str                     # e.g. "stages.project"
    inputs: Callable[[PipelineConfig], tuple[str, ...]]
    partitioned: bool = False       # commits one partition (sequence) at a time
    enabled: Callable[[PipelineConfig], bool] = lambda cfg: True
    extra_sections: tuple[str, ...] = ()  # other config sections it reads (passed as kwargs)
    # -- what it reads of the sequences (docs/store.md §1.3) --
    # A per-sequence stage's content is one part per sequence, each a function of that sequence
    # alone (and of its non-sequence inputs): it gets a static key per sequence.
    per_sequence: bool = False
    # The splits it reads. A per-sequence stage covers the split config's sequences of these
    # splits; any other stage reads only these sequences of its per-sequence inputs, so its key
    # follows their per-sequence keys and nothing else of those inputs.
    reads: Callable[[PipelineConfig], tuple[str, ...]] = _all_splits
    # Per-sequence stage: its sequences -> their split (None: not in the split config), when
    # they are not the split config's (simulate simulates its own list).
    sequences: Callable[[PipelineConfig], Mapping[int, str | None]] | None = None
    # Per-sequence stage: the splits its artifact-level files depend on (project's stats.json on
    # the train sequences); a consumer's key covers these sequences too.
    shared_splits: tuple[str, ...] = ()
    # Per-sequence stage: the content identity of each sequence's source data, computed without
    # running the stage: (cfg, cache file) -> {seq: digest of its files' identities}, the key
    # material; `data_files`: (cfg, cache file, seqs) -> {seq: {root-relative file: identity}},
    # the maps behind those digests (kept in the partition manifests, so that status --explain
    # names the file that changed).
    data: Callable[[PipelineConfig, Path | None], Mapping[int, Any]] | None = None
    data_files: Callable[[PipelineConfig, Path | None, Sequence[int]],
                         Mapping[int, Mapping[str, str] | None]] | None = None
    # The roots that root-relative data paths in its artifact resolve against, under the
    # consumer's own config and store ((cfg, the stage's loaded inputs) -> roots).
    roots: Callable[[PipelineConfig, Mapping[str, Any]], tuple[Path, ...]] | None = None
    # -- what a route leaves unread (decision 0247) --
    # Project packages the stage imports only on a route this config does not take (a name
    # covers its modules; what only they reach goes too), and extra config sections it then
    # does not read: both stay out of its key, and the runner passes such a section as None.
    # Stage 2 on the paper's tokens never imports the detection head: an edit of the head's
    # code or of detect_predict's settings keeps its LoRA (tests/stages/vlm/test_stage2.py
    # runs that route with the excluded packages unimportable).
    unread_code: Callable[[PipelineConfig], tuple[str, ...]] = lambda cfg: ()
    unread_sections: Callable[[PipelineConfig], tuple[str, ...]] = lambda cfg: ()

    @property
    def section(self) -> str:
        """The stage's own config section (same name as the stage)."""
        return self.name

    @property
    def sections(self) -> tuple[str, ...]:
        """Every config section the stage may read."""
        return (self.name, *self.extra_sections)

    def read_sections(self, cfg: PipelineConfig) -> tuple[str, ...]:
        """The config sections in its recipe key under `cfg`: those its route reads."""
        unread = set(self.unread_sections(cfg))
        return tuple(s for s in self.sections if s not in unread)


def _unread_without_the_head(*names: str) -> Callable[[PipelineConfig], tuple[str, ...]]:
    # Stage 2 imports the detection library and reads detect_predict's settings only when it
    # reads the head's predictions
    return lambda cfg: () if cfg.finetune.reads_head else names


def _always(*names: str) -> Callable[[PipelineConfig], tuple[str, ...]]:
    return lambda cfg: names


def _lm_prior_enabled(cfg: PipelineConfig) -> bool:
    # A pretrained VLM from a local path needs no text-only prior (paper profile).
    return cfg.lm_prior.enabled and cfg.vlm.path is None


def _lm_prior_inputs(cfg: PipelineConfig) -> tuple[str, ...]:
    siglip = cfg.lm_prior.vision and cfg.lm_prior.vision_tower == "siglip"
    return (("captions",) + (("ingest",) if cfg.lm_prior.vision else ())
            + (("siglip_prior",) if siglip and _siglip_prior_enabled(cfg) else ()))


def _with_lm_prior(*names: str) -> Callable[[PipelineConfig], tuple[str, ...]]:
    return lambda cfg: names + (("lm_prior",) if _lm_prior_enabled(cfg) else ())


def _captioner_inputs(*names: str) -> Callable[[PipelineConfig], tuple[str, ...]]:
    """`names`, the LM prior when the VLM is the demo one, and the `detect` head when Stage 2
    reads its set predictions (`finetune.encoder: radar_detections`)."""
    with_prior = _with_lm_prior(*names)
    return lambda cfg: with_prior(cfg) + (("detect",) if cfg.finetune.reads_head else ())


def _siglip_prior_enabled(cfg: PipelineConfig) -> bool:
    # A pretrained SigLIP from a local path needs no demo stand-in (paper profile).
    return cfg.siglip_prior.enabled and cfg.teacher.model_path is None


def _teacher_inputs(cfg: PipelineConfig) -> tuple[str, ...]:
    return ("ingest",) + (("siglip_prior",) if _siglip_prior_enabled(cfg) else ())


def _ingest_inputs(cfg: PipelineConfig) -> tuple[str, ...]:
    return ("simulate",) if cfg.ingest.source == "sim" else ()


def _score_inputs(cfg: PipelineConfig) -> tuple[str, ...]:
    return (("ingest", "project", "captions") + (() if cfg.score.predictions else ("decode",))
            + (("detect_predict",) if cfg.detect.enabled else ()))


def _splits(*names: str) -> Callable[[PipelineConfig], tuple[str, ...]]:
    return lambda cfg: names


def _simulated(cfg: PipelineConfig) -> dict[int, str | None]:
    from schemas.simulate import simulated_sequences

    return {s: cfg.ingest.split.of(s) for s in simulated_sequences(cfg.simulate)}


def _ingest_data(cfg: PipelineConfig, cache: Path | None) -> Mapping[int, Any]:
    """K-RADAR source: a digest of each split sequence's files by content
    (stages/kradar/identity.py)."""
    if cfg.ingest.source != "kradar":
        return {}
    from stages.kradar.identity import sequences_digest

    wanted = [s for split in SPLITS for s in getattr(cfg.ingest.split, split)]
    return sequences_digest(cfg.ingest.roots, wanted, cache)


def _ingest_data_files(cfg: PipelineConfig, cache: Path | None,
                       seqs: Sequence[int]) -> Mapping[int, Mapping[str, str] | None]:
    """K-RADAR source: these sequences' {file: identity}, the maps behind their digests."""
    if cfg.ingest.source != "kradar":
        return {}
    from stages.kradar.identity import sequences_identity

    return sequences_identity(cfg.ingest.roots, seqs, cache)


def _ingest_roots(cfg: PipelineConfig, inputs: Mapping[str, Any]) -> tuple[Path, ...]:
    """Where frames.jsonl's root-relative paths resolve: the simulate artifact of the consumer's
    own store, or its own ingest.roots."""
    if cfg.ingest.source == "sim":
        return (inputs["simulate"].path / "parts",)
    return tuple(Path(r) for r in cfg.ingest.roots)


STAGES: tuple[StageSpec, ...] = (
    StageSpec("simulate", "stages.simulate", _always(), partitioned=True, per_sequence=True,
              sequences=_simulated, enabled=lambda cfg: cfg.ingest.source == "sim"),
    StageSpec("ingest", "stages.ingest", _ingest_inputs, partitioned=True, per_sequence=True,
              data=_ingest_data, data_files=_ingest_data_files, roots=_ingest_roots),
    StageSpec("project", "stages.project", _always("ingest"), partitioned=True,
              per_sequence=True, shared_splits=("train",)),
    StageSpec("captions", "stages.captions", _always("ingest"), per_sequence=True),
    # Its recipe reads only the val frames (a transfer measurement) and the geometry.
    StageSpec("siglip_prior", "stages.siglip_prior", _always("ingest"),
              enabled=_siglip_prior_enabled, reads=_splits("val")),
    # With lm_prior.vision it renders its own scenes at the ingest artifact's camera geometry;
    # with lm_prior.vision_tower=siglip, through siglip_prior's tower.
    StageSpec("lm_prior", "stages.lm_prior", _lm_prior_inputs, enabled=_lm_prior_enabled,
              extra_sections=("vlm", "captions"), reads=_splits("train")),
    StageSpec("teacher", "stages.teacher", _teacher_inputs, partitioned=True, per_sequence=True,
              reads=lambda cfg: tuple(cfg.teacher.splits)),
    # Not the LM prior: Stage 1 never runs the LM, so caption-format variants share one align
    # (decision 0211); `vlm` for the projector's width.
    StageSpec("align", "stages.align", _always("ingest", "project", "teacher"),
              extra_sections=("vlm",), reads=_splits(*TRAIN_VAL)),
    # The set-prediction head: trains on train, selects its epoch on val; detect_predict
    # predicts val (its threshold) and test, so a test edit reruns only the prediction.
    StageSpec("detect", "stages.detect", _always("ingest", "project", "align"),
              enabled=lambda cfg: cfg.detect.enabled, extra_sections=("captions",),
              reads=_splits(*TRAIN_VAL)),
    StageSpec("detect_predict", "stages.detect_predict",
              _always("ingest", "project", "align", "detect"),
              enabled=lambda cfg: cfg.detect.enabled, extra_sections=("captions",),
              reads=_splits("val", "test")),
    StageSpec("finetune", "stages.finetune",
              _captioner_inputs("ingest", "project", "captions", "align"),
              # the head's tokens state what detect_predict's rule writes, chosen on val by
              # its settings (finetune.head_tokens, decision 0236)
              extra_sections=("vlm", "captions", "detect_predict"), reads=_splits(*TRAIN_VAL),
              unread_code=_unread_without_the_head("stages.detection"),
              unread_sections=_unread_without_the_head("detect_predict")),
    StageSpec("decode", "stages.decode",
              _captioner_inputs("ingest", "project", "captions", "align", "finetune"),
              extra_sections=("vlm",), reads=lambda cfg: tuple(cfg.decode.splits),
              unread_code=_unread_without_the_head("stages.detection")),
    # The prior baseline is the modal train caption; the rest is the scored split (val or test).
    StageSpec("score", "stages.score", _score_inputs,
              reads=lambda cfg: ("train", cfg.score.split)),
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


def split_lists(cfg: Any) -> dict[str, list[int]]:
    """The split config: split -> its sequence ids."""
    return {s: list(getattr(cfg.ingest.split, s)) for s in SPLITS}


@dataclass(frozen=True)
class StageTable:
    stages: tuple[StageSpec, ...]
    config_model: type = PipelineConfig
    outputs_model: Callable[[str], type] = default_outputs_model
    profile: str | None = None  # default YAML profile; None: pipeline/profiles/demo.yaml
    split_lists: Callable[[Any], Mapping[str, list[int]]] = split_lists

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
