"""`captions` stage: ground-truth prose and JSON captions per frame."""
from __future__ import annotations

import string
from typing import Literal

from pydantic import Field, field_validator

from .base import AzimuthDeg, Outputs, RangeM, Section

# Placeholders each prose template may use (docs/captions.md).
_FIELDS = {"none": {"count"}, "one": {"count", "objects"}, "many": {"count", "objects"},
           "object": {"article", "cls", "bearing", "range", "azimuth"}, "separator": set()}
_REQUIRED = {"one": {"objects"}, "many": {"objects"}, "object": {"cls", "range", "bearing"}}


class ProseTemplates(Section):
    """str.format templates of the prose caption; defaults give the paper's sentence."""

    none: str = "There are no objects."
    one: str = "There is 1 object: {objects}."
    many: str = "There are {count} objects. Closest: {objects}."
    object: str = "{article} {cls} {bearing} at {range} m"
    separator: str = ", "

    @field_validator("none", "one", "many", "object", "separator")
    @classmethod
    def _placeholders(cls, value: str, info) -> str:
        try:
            used = {f for _, f, _, _ in string.Formatter().parse(value) if f is not None}
        except ValueError as exc:
            raise ValueError(f"bad template {value!r}: {exc}") from None
        allowed, required = _FIELDS[info.field_name], _REQUIRED.get(info.field_name, set())
        if used - allowed:
            raise ValueError(f"unknown placeholder(s) {sorted(used - allowed)} in {value!r}; "
                             f"allowed: {sorted(allowed)}")
        if required - used:
            raise ValueError(f"template {value!r} must use {sorted(required - used)}")
        return value


class CaptionsConfig(Section):
    format: Literal["prose", "json"] = "json"  # the format training and scoring use
    top_k: int = Field(4, ge=1, le=1000)
    max_range_m: RangeM = 80.0
    max_abs_azimuth_deg: AzimuthDeg = 53.0
    json_count: bool = True  # JSON captions lead with {"count": N} (decision 0041)
    prose: ProseTemplates = Field(default_factory=ProseTemplates)


class CaptionsOutputs(Outputs):
    format: str
    n_frames: int
    top_k: int
    class_words: dict[str, str]
    n_objects_fov: int        # objects in the FOV over all frames
    n_objects_described: int  # of those, described in captions (top_k per frame)
    json_count: bool
    max_range_m: float
    max_abs_azimuth_deg: float
