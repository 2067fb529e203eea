"""Parsers for generated captions (prose and JSON) -> objects + a parse status. Never raise.

Status: `ok` — the caption reads as a well-formed caption of its format; `partial` — objects
were recovered but something was off (truncated JSON, an unknown class, a missing field, a
count that disagrees with the list); `failed` — nothing usable (scored as no predictions).
See docs/captions.md for what each parser accepts.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field

from . import sectors
from .numbers import to_count, to_float, words_to_digits
from .vocab import CLASS_RE, SURFACE_FORMS, normalise_class

OK, PARTIAL, FAILED = "ok", "partial", "failed"
MAX_TEXT = 20_000        # longer generations are truncated before parsing (bounded work)
MAX_QUANTITY = 50        # "two pedestrians" expands to 2 objects; absurd quantities are capped


@dataclass(frozen=True)
class ParsedObject:
    cls: str                        # caption class word
    range_m: float | None = None
    azimuth_deg: float | None = None
    sector: int | None = None       # 0 = far left … 6 = far right


@dataclass
class Parsed:
    objects: list[ParsedObject] = field(default_factory=list)
    status: str = FAILED
    count: int | None = None        # the object count the caption states, if any
    issues: list[str] = field(default_factory=list)


def parse(text, fmt: str, top_k: int | None = None) -> Parsed:
    """Parse one generated caption of format `fmt` ("prose" | "json")."""
    if not isinstance(text, str):
        return Parsed(issues=[f"not a string: {type(text).__name__}"])
    text = _strip_fences(text[:MAX_TEXT])
    result = parse_json(text) if fmt == "json" else parse_prose(text)
    _check_count(result, top_k)
    return result


def _strip_fences(text: str) -> str:
    return re.sub(r"```[a-zA-Z]*", " ", text)


def _check_count(res: Parsed, top_k: int | None) -> None:
    """A stated count must cover the list, and a short list must be the whole count."""
    if res.status == FAILED or res.count is None:
        return
    n = len(res.objects)
    if res.count < n or (res.count > n and (top_k is None or n < top_k)):
        res.issues.append(f"count {res.count} disagrees with {n} listed objects")
        res.status = PARTIAL


# --- bearing phrases -------------------------------------------------------------------------
_BEARING_RE = re.compile(
    r"\b(?:(?P<mod>far|slightly|a\s+bit|a\s+little|somewhat)[\s-]+)?"
    r"(?:(?:to|on|towards?)\s+(?:the\s+|your\s+)?)?(?:(?P<mod2>far)[\s-]+)?"
    r"(?P<side>left|right)\b"
    r"|\b(?P<ahead>(?:straight|directly|dead)\s+ahead|ahead|in\s+front|centre|center)\b")


def _sector_from_phrase(text: str) -> int | None:
    m = _BEARING_RE.search(text)
    if m is None:
        return None
    if m.group("ahead"):
        return 3
    mod = (m.group("mod") or m.group("mod2") or "").split()
    offset = 3 if mod[:1] == ["far"] else 1 if mod else 2
    return 3 - offset if m.group("side") == "left" else 3 + offset


# --- prose -----------------------------------------------------------------------------------
_COUNT_RE = re.compile(
    r"\b(?:there\s+(?:is|are)\s+)?(?P<n>\d+|no)\s+(?:detected\s+|visible\s+)?"
    r"(?:objects?|obstacles?|targets?|things?)\b")
_RANGE_RE = re.compile(r"(?P<v>[-+]?\d+(?:\.\d+)?)\s*(?:m|meters?|metres?)(?![a-z])")
_DEG_RE = re.compile(r"(?P<v>[-+]?\d+(?:\.\d+)?)\s*(?:°|deg\b|degrees?\b)")
_NUM_RE = re.compile(r"[-+]?\d+(?:\.\d+)?")
_TRAILING_QTY_RE = re.compile(r"(?P<q>\d+)\s*$")


def parse_prose(text: str) -> Parsed:
    t = words_to_digits(" ".join(text.lower().split()))
    res = Parsed()
    m = _COUNT_RE.search(t)
    if m:
        res.count = 0 if m.group("n") == "no" else to_count(m.group("n"))
        t = t[:m.start()] + " " + t[m.end():]
    mentions = list(CLASS_RE.finditer(t))
    bad = False
    for i, mention in enumerate(mentions):
        word, plural = SURFACE_FORMS[mention.group(1)]
        seg_end = mentions[i + 1].start() if i + 1 < len(mentions) else len(t)
        segment = t[mention.end():seg_end]
        before = t[mentions[i - 1].end() if i else 0:mention.start()]
        qty_m = _TRAILING_QTY_RE.search(before)
        qty = int(qty_m.group("q")) if qty_m and len(qty_m.group("q")) < 4 else 1
        # The next object's quantity ("…at 13 m, 2 pedestrians") is not part of this segment.
        if i + 1 < len(mentions):
            segment = _TRAILING_QTY_RE.sub("", segment)
        r = _RANGE_RE.search(segment)
        deg = _DEG_RE.search(segment)
        if r is None:  # no unit: fall back to a bare number that is not an angle
            nums = [n for n in _NUM_RE.finditer(segment) if not deg or n.start() != deg.start()]
            r = nums[0] if nums else None
        rng = to_float(r.group(0) if r.re is _NUM_RE else r.group("v")) if r else None
        az = to_float(deg.group("v")) if deg else None
        sector = sectors.sector_of(az) if az is not None else _sector_from_phrase(segment)
        if rng is None or sector is None or qty > MAX_QUANTITY or (qty > 1 and not plural):
            bad = True
        res.objects.extend([ParsedObject(word, rng, az, sector)] * min(qty, MAX_QUANTITY))
    if res.count is None and not res.objects:
        res.issues.append("no object count and no object found")
        return res
    if res.count is None:
        res.issues.append("no object count stated")
    if bad:
        res.issues.append("an object lacks range or bearing, or has an odd quantity")
    res.status = PARTIAL if (bad or res.count is None) else OK
    return res


# --- JSON ------------------------------------------------------------------------------------
_CLASS_KEYS = ("class", "cls", "type", "label", "category", "object", "name", "class_name")
_RANGE_KEYS = ("range_m", "rng", "range", "r", "dist", "distance", "distance_m", "range_meters",
               "rng_m")
_AZ_KEYS = ("azimuth_deg", "az_deg", "azimuth", "az", "bearing_deg", "angle", "angle_deg")
_SECTOR_KEYS = ("sector", "bearing", "direction", "position", "side")
_COUNT_KEYS = ("count", "n_objects", "num_objects", "n", "total")
_FLAT_OBJ_RE = re.compile(r"\{[^{}\[\]]*\}")
_KV_RE = re.compile(r"""["']?(?P<k>[A-Za-z_]+)["']?\s*[:=]\s*"""
                    r"""(?:"(?P<s>[^"]*)"|'(?P<s2>[^']*)'|(?P<v>[-+]?[\w.]+))""")
_COUNT_KV_RE = re.compile(r"""["']?(?:count|n_objects|num_objects)["']?\s*:\s*(?P<v>\d{1,7})""")


def _lenient_dict(chunk: str) -> dict:
    try:
        d = json.loads(chunk)
        if isinstance(d, dict):
            return d
    except (ValueError, RecursionError):
        pass
    return {m.group("k").lower(): next(g for g in (m.group("s"), m.group("s2"), m.group("v"))
                                       if g is not None)
            for m in _KV_RE.finditer(chunk)}


def _first(d: dict, keys: tuple[str, ...]):
    lowered = {str(k).lower(): v for k, v in d.items()}
    return next((lowered[k] for k in keys if k in lowered), None)


def _json_object(d: dict) -> tuple[ParsedObject | None, bool]:
    """(object or None, complete?) from one dict of a JSON caption."""
    raw_cls = _first(d, _CLASS_KEYS)
    cls = normalise_class(raw_cls) if isinstance(raw_cls, str) else None
    if cls is None:
        return None, False
    rng = to_float(_first(d, _RANGE_KEYS))
    az = to_float(_first(d, _AZ_KEYS))
    if az is not None:
        sector = sectors.sector_of(az)
    else:
        phrase = _first(d, _SECTOR_KEYS)
        sector = _sector_from_phrase(words_to_digits(phrase.lower())) \
            if isinstance(phrase, str) else None
    return ParsedObject(cls, rng, az, sector), rng is not None and az is not None


def _strict(text: str):
    """(value, is_json): the caption as one JSON value (dict or list) between its outermost
    brackets, else as a Python literal (is_json False), else (None, False)."""
    starts = [i for i in (text.find("{"), text.find("[")) if i >= 0]
    if not starts:
        return None, False
    start = min(starts)
    end = text.rfind("}" if text[start] == "{" else "]")
    if end < start:
        return None, False
    try:
        return json.loads(text[start:end + 1]), True
    except (ValueError, RecursionError):
        pass
    # Python-style literals ({'objects': []}): their meaning is plain. literal_eval evaluates
    # literals only (no names, no calls); the text is already capped at MAX_TEXT.
    import ast
    try:
        value = ast.literal_eval(text[start:end + 1])
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return None, False
    return (value, False) if isinstance(value, (dict, list)) else (None, False)


def parse_json(text: str) -> Parsed:
    res = Parsed()
    value, is_json = _strict(text)
    if isinstance(value, dict) and isinstance(value.get("objects"), list):
        items, clean = value["objects"], True
        res.count = to_count(_first(value, _COUNT_KEYS))
    elif isinstance(value, list):
        items, clean = value, True
    else:
        # Truncated or malformed: recover every complete flat {...} and any stated count.
        items = [_lenient_dict(c) for c in _FLAT_OBJ_RE.findall(text)]
        clean = False
        m = _COUNT_KV_RE.search(text)
        res.count = to_count(m.group("v")) if m else None
        if isinstance(value, dict):  # valid JSON without an "objects" list
            res.issues.append('no "objects" list')
    complete = True
    for item in items:
        obj, ok = _json_object(item) if isinstance(item, dict) else (None, False)
        complete &= ok
        if obj is not None:
            res.objects.append(obj)
    if not clean and not res.objects and res.count is None:
        res.issues.append("no JSON caption found")
        return res
    if not clean:
        res.issues.append("not valid JSON (truncated or malformed); complete objects recovered")
    elif not is_json:
        res.issues.append("a Python literal, not JSON (single quotes); read as such")
        clean = False
    if not complete:
        res.issues.append("an object has an unknown class or lacks range/azimuth")
    res.status = OK if clean and complete else PARTIAL
    return res
