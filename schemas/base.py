"""Base classes every config section and manifest derives from."""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict

SCHEMA_VERSION = 1


class Section(BaseModel):
    """A validated config section. Unknown keys are errors (a typo must never be ignored)."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              allow_inf_nan=False)


class Outputs(BaseModel):
    """The stage-specific `outputs` object inside an artifact manifest.

    It carries small facts downstream stages or users need (metrics, shapes, format);
    bulk data lives in files next to the manifest.
    """

    model_config = ConfigDict(extra="forbid")


# A config value naming a file whose *content* (not its path) belongs in the recipe key,
# e.g. `score.predictions`: the runner replaces it by the file's digest when hashing.
from typing import Annotated, Literal  # noqa: E402

from pydantic import Field  # noqa: E402

ContentFile = Annotated[str, Field(json_schema_extra={"recipe": "content"})]


# Bounds every count, size, rate and fraction of a config carries (issue 17): a bad value is
# rejected when the config is loaded, naming the key, instead of failing (or silently training
# nothing) stages later. Upper bounds are sanity limits far above any real setting.
Seed = Annotated[int, Field(ge=0, le=2**32 - 1)]            # numpy's seed range
Epochs = Annotated[int, Field(ge=1, le=100_000)]
Steps = Annotated[int, Field(ge=1, le=100_000_000)]
BatchSize = Annotated[int, Field(ge=1, le=65_536)]
Procs = Annotated[int, Field(ge=1, le=1024)]               # processes / ranks (>= 1)
Workers = Annotated[int, Field(ge=0, le=1024)]             # helper processes (0: in-process)
# auto: bf16 autocast on a CPU with AMX/AVX512-BF16 or a bf16 GPU, else fp32 (decision 0201)
Precision = Literal["auto", "bfloat16", "float32"]
Count = Annotated[int, Field(ge=1, le=100_000_000)]        # anything of which one is the least
LearningRate = Annotated[float, Field(gt=0, le=10)]
Decay = Annotated[float, Field(ge=0, le=10)]               # weight decay, loss weights (0: off)
Fraction = Annotated[float, Field(ge=0, le=1)]
RangeM = Annotated[float, Field(gt=0, le=1000)]            # metres of radar range
AzimuthDeg = Annotated[float, Field(gt=0, le=90)]          # half-width of a field of view
SequenceId = Annotated[int, Field(ge=1, le=1_000_000)]     # K-RADAR sequence folder number
ImageSize = Annotated[int, Field(ge=8, le=16_384)]          # pixels of an image side
GridSide = Annotated[int, Field(ge=1, le=256)]             # tokens along one side of a grid


def holdout_below_corpus(holdout: int, info) -> int:
    """A pretraining corpus's `holdout` must leave scenes to train on: the `holdout` validator
    of every section with `corpus_size` (`field_validator("holdout")(holdout_below_corpus)`)."""
    corpus = info.data.get("corpus_size")
    if corpus is not None and holdout >= corpus:
        raise ValueError(f"must be smaller than corpus_size ({corpus})")
    return holdout
