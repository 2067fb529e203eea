"""Base classes every config section and manifest derives from."""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict

SCHEMA_VERSION = 1


class Section(BaseModel):
    """A validated config section. Unknown keys are errors (a typo must never be ignored)."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class Outputs(BaseModel):
    """The stage-specific `outputs` object inside an artifact manifest.

    It carries small facts downstream stages or users need (metrics, shapes, format);
    bulk data lives in files next to the manifest.
    """

    model_config = ConfigDict(extra="forbid")


# A config value naming a file whose *content* (not its path) belongs in the recipe key,
# e.g. `score.predictions`: the runner replaces it by the file's digest when hashing.
from typing import Annotated  # noqa: E402

from pydantic import Field  # noqa: E402

ContentFile = Annotated[str, Field(json_schema_extra={"recipe": "content"})]
