"""Class words: K-RADAR class names -> caption words, and the words a parser accepts.

The mapping is documented in docs/captions.md (decision 0040). Caption words are what ground
truth captions say; `SYNONYMS` adds what other captioners (or a drifting model) may say instead.
"""
from __future__ import annotations

import re

# K-RADAR class name -> the word(s) the captions use. Index in this dict = class id.
CLASS_WORDS: dict[str, str] = {
    "Sedan": "sedan",
    "Bus or Truck": "truck",
    "Motorcycle": "motorcycle",
    "Bicycle": "bicycle",
    "Bicycle Group": "bicycle group",
    "Pedestrian": "pedestrian",
    "Pedestrian Group": "pedestrian group",
}
WORDS: tuple[str, ...] = tuple(CLASS_WORDS.values())
WORD_ID: dict[str, int] = {w: i for i, w in enumerate(WORDS)}

# Plural of each caption word (used by the prose renderer's "two pedestrians" style and parser).
PLURALS: dict[str, str] = {
    "sedan": "sedans",
    "truck": "trucks",
    "motorcycle": "motorcycles",
    "bicycle": "bicycles",
    "bicycle group": "bicycle groups",
    "pedestrian": "pedestrians",
    "pedestrian group": "pedestrian groups",
}

# Other surface forms -> caption word. Singular forms only; plurals are derived below.
SYNONYMS: dict[str, str] = {
    "car": "sedan", "automobile": "sedan", "saloon": "sedan",
    "bus or truck": "truck", "bus": "truck", "lorry": "truck",
    "motorbike": "motorcycle", "motorcyclist": "motorcycle", "scooter": "motorcycle",
    "bike": "bicycle", "cyclist": "bicycle", "bicyclist": "bicycle",
    "group of cyclists": "bicycle group", "group of bicycles": "bicycle group",
    "cyclist group": "bicycle group", "group of bikes": "bicycle group",
    "person": "pedestrian", "walker": "pedestrian",
    "group of pedestrians": "pedestrian group", "group of people": "pedestrian group",
    "crowd": "pedestrian group", "pedestrian crowd": "pedestrian group",
}
# Irregular or multi-word plurals the regular "+s" rule gets wrong.
_EXTRA_PLURALS: dict[str, str] = {
    "people": "pedestrian", "persons": "pedestrian", "buses": "truck", "busses": "truck",
    "buses or trucks": "truck", "groups of cyclists": "bicycle group",
    "groups of bicycles": "bicycle group", "groups of bikes": "bicycle group",
    "groups of pedestrians": "pedestrian group", "groups of people": "pedestrian group",
    "crowds": "pedestrian group",
}


def _surface_forms() -> dict[str, tuple[str, bool]]:
    """Every accepted phrase -> (caption word, is_plural)."""
    forms: dict[str, tuple[str, bool]] = {}
    for word in WORDS:
        forms[word] = (word, False)
        forms[PLURALS[word]] = (word, True)
    for syn, word in SYNONYMS.items():
        forms.setdefault(syn, (word, False))
        forms.setdefault(syn + "s", (word, True))
    for plural, word in _EXTRA_PLURALS.items():
        forms[plural] = (word, True)
    return forms


SURFACE_FORMS: dict[str, tuple[str, bool]] = _surface_forms()

# Longest phrase first so "pedestrian group" wins over "pedestrian", "bus or truck" over "bus".
CLASS_RE = re.compile(
    r"\b(" + "|".join(re.escape(f) for f in sorted(SURFACE_FORMS, key=len, reverse=True))
    + r")\b")


def class_word(kradar_class: str) -> str:
    """The caption word for a K-RADAR class name; ValueError names the unknown class."""
    try:
        return CLASS_WORDS[kradar_class]
    except KeyError:
        raise ValueError(f"unknown K-RADAR class {kradar_class!r}; known: "
                         f"{', '.join(CLASS_WORDS)}") from None


def normalise_class(text: str) -> str | None:
    """Map any accepted surface form (any case, singular or plural) to its caption word."""
    key = " ".join(str(text).lower().replace("_", " ").replace("-", " ").split())
    hit = SURFACE_FORMS.get(key)  # lower-cased K-RADAR names are all surface forms too
    return hit[0] if hit else None
