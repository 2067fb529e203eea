"""`simulate` stage (demo profile only): a K-RADAR-format tree written by the simulator."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from .base import Count, Outputs, Procs, Section, Seed, SequenceId
from .ingest import Weather


class SceneConfig(Section):
    """A sequence that re-drives another one's route (road, light, density and traffic) in a
    weather of its own, optionally at a severity (`pipeline sweep` writes these; decision 0210)."""
    route: SequenceId
    weather: Weather
    # In the weather's unit: fog visibility in metres, lightsnow/heavysnow snowfall in mm/h
    # (stages/kradar/weather.py); None: the named weather's own row.
    severity: float | None = Field(None, gt=0, le=1_000_000)

    @model_validator(mode="after")
    def _has_severity(self) -> "SceneConfig":
        if self.severity is not None and self.weather not in ("fog", "lightsnow", "heavysnow"):
            raise ValueError(f"weather {self.weather!r} has no severity (fog: visibility m, "
                             "lightsnow/heavysnow: snowfall mm/h)")
        return self


class SimulateConfig(Section):
    geometry: Literal["full", "demo", "test"] = "demo"
    frames_per_sequence: Count = 40
    # Frames of each sequence outside Table II (the demo's extra train ones), so more scenes can
    # cost no more frames; None: frames_per_sequence. 48 × 20 lost to 48 × 40 (decision 0068).
    extra_frames_per_sequence: Count | None = None
    # None: the paper's 19 (Table II) + the demo's extras. Not in a sequence's own key: adding a
    # sequence simulates only that one (docs/store.md §1.3).
    sequences: list[SequenceId] | None = Field(None, json_schema_extra={"recipe": "sequences"})
    # Keep every n-th 10 Hz frame: the demo's few frames then span a longer drive (more
    # objects entering and leaving), which a model needs to learn counts from radar.
    frame_stride: int = Field(5, ge=1, le=10_000)
    # Extra sequences (id -> route, weather, severity), simulated besides `sequences`. A
    # sequence's key holds only its own entry (docs/store.md §1.3).
    scenes: dict[SequenceId, SceneConfig] = Field(
        default_factory=dict, json_schema_extra={"recipe": "per_sequence"})
    seed: Seed = 0
    label_version: Literal["v1.0", "v1.0-short", "v1.1", "v2.0", "v2.0-oneline", "v2.1"] = "v1.0"
    workers: Procs = 2  # parallel processes (sequences); the files do not depend on it


    @model_validator(mode="after")
    def _scenes_are_new(self) -> "SimulateConfig":
        from .ingest import (DEMO_EXTRA_TEST, DEMO_EXTRA_TRAIN, DEMO_EXTRA_VAL, PAPER_TEST,
                             PAPER_TRAIN, PAPER_VAL)

        fixed = set(PAPER_TRAIN + PAPER_VAL + PAPER_TEST + DEMO_EXTRA_TRAIN + DEMO_EXTRA_VAL
                    + DEMO_EXTRA_TEST)
        for seq, scene in self.scenes.items():
            if seq in fixed or seq in (self.sequences or ()):
                raise ValueError(f"scenes.{seq}: sequence {seq} already has its own conditions; "
                                 "a scene needs a new sequence id")
            if scene.route in self.scenes:
                raise ValueError(f"scenes.{seq}.route: {scene.route} is itself a scene; "
                                 "route a scene to a sequence with its own conditions")
        return self


class SimulateOutputs(Outputs):
    sequences: list[int]
    n_frames: int
    geometry: str


def simulated_sequences(cfg: SimulateConfig) -> list[int]:
    """The sequences a simulate config writes: its list, else the paper's 19 (Table II) and the
    demo's extra train, val and test sequences, plus its `scenes` (as stages.kradar.simulator.simulate_tree).
    Static, so keys are computed without importing the simulator."""
    from .ingest import (DEMO_EXTRA_TEST, DEMO_EXTRA_TRAIN, DEMO_EXTRA_VAL, PAPER_TEST,
                         PAPER_TRAIN, PAPER_VAL)

    if cfg.sequences is not None:
        return sorted(set(cfg.sequences) | set(cfg.scenes))
    return sorted(set(PAPER_TRAIN + PAPER_VAL + PAPER_TEST + DEMO_EXTRA_TRAIN + DEMO_EXTRA_VAL
                      + DEMO_EXTRA_TEST) | set(cfg.scenes))
