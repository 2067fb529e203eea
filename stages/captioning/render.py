"""Ground-truth captions from a frame's objects (design.md §5, the paper's §III-C).

Objects -> FOV filter (|az| ≤ 53°, range ≤ 80 m) -> sort by range -> count all, describe the
closest top_k -> prose and JSON text. Pure functions of their inputs: deterministic.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass

from . import sectors
from .vocab import class_word


@dataclass(frozen=True)
class CaptionObject:
    cls: str            # caption class word ("sedan")
    range_m: float
    azimuth_deg: float  # physical, positive left

    @property
    def sector(self) -> int:
        return sectors.sector_of(self.azimuth_deg)

    def as_json(self) -> dict:
        return {"class": self.cls, "range_m": round(self.range_m, 2),
                "azimuth_deg": round(self.azimuth_deg, 2),
                "sector": sectors.NAMES[self.sector]}


@dataclass(frozen=True)
class ProseTemplates:
    """Prose templates; `{objects}` is the comma-joined object phrases (see CaptionsConfig)."""
    none: str = "There are no objects."
    one: str = "There is 1 object: {objects}."
    many: str = "There are {count} objects. Closest: {objects}."
    object: str = "{article} {cls} {bearing} at {range} m"
    separator: str = ", "


def half_up(x: float) -> int:
    """Round half away from zero (Python's round() is banker's rounding)."""
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


def select(objects: list[dict], *, top_k: int, max_range_m: float = 80.0,
           max_abs_azimuth_deg: float = 53.0) -> tuple[int, list[CaptionObject]]:
    """(number of objects in the FOV, the closest top_k of them) from ingest's objects."""
    fov = [CaptionObject(class_word(o["class"]), float(o["range_m"]), float(o["azimuth_deg"]))
           for o in objects
           if abs(o["azimuth_deg"]) <= max_abs_azimuth_deg and o["range_m"] <= max_range_m]
    # Ties on range are broken by bearing (left first) then class, so order never depends on
    # the label file's line order.
    fov.sort(key=lambda o: (o.range_m, -o.azimuth_deg, o.cls))
    return len(fov), fov[:top_k]


def _article(word: str) -> str:
    return "an" if word[:1] in "aeiou" else "a"


def prose(count: int, objects: list[CaptionObject], t: ProseTemplates = ProseTemplates()) -> str:
    phrases = t.separator.join(
        t.object.format(article=_article(o.cls), cls=o.cls, bearing=sectors.PHRASES[o.sector],
                        range=half_up(o.range_m), azimuth=half_up(o.azimuth_deg))
        for o in objects)
    if count == 0:
        return t.none
    text = t.one if count == 1 else t.many
    return text.format(count=count, objects=phrases)


def json_caption(count: int, objects: list[CaptionObject], *, with_count: bool = True) -> str:
    """Compact JSON (fewer tokens); key order class, azimuth_deg, range_m as in the paper."""
    body = {"count": count} if with_count else {}
    body["objects"] = [{"class": o.cls, "azimuth_deg": half_up(o.azimuth_deg),
                        "range_m": half_up(o.range_m)} for o in objects]
    return json.dumps(body, separators=(",", ":"))


def captions(objects: list[dict], cfg) -> tuple[int, list[CaptionObject], str, str]:
    """(FOV count, described objects, prose, JSON) of one frame's objects under a
    `CaptionsConfig` (the `captions` stage's rows, and `lm_prior`'s captions of rendered
    scenes)."""
    count, objs = select(objects, top_k=cfg.top_k, max_range_m=cfg.max_range_m,
                         max_abs_azimuth_deg=cfg.max_abs_azimuth_deg)
    return count, objs, prose(count, objs, cfg.prose), json_caption(count, objs,
                                                                    with_count=cfg.json_count)
