"""What a generative model really emits: the parsers recover it, and never raise."""
from __future__ import annotations

import math
import random

import pytest

from stages.captioning import render
from stages.captioning.parse import FAILED, OK, PARTIAL, parse
from stages.captioning.vocab import WORDS


def _objs(res):
    return [(o.cls, o.range_m, o.azimuth_deg, o.sector) for o in res.objects]


def test_json_fences_prose_and_key_spellings():
    text = ('Sure! Here is the scene:\n```json\n{"objects":[{"class":"Sedan","az_deg":-9,'
            '"rng":13},{"cls":"cars","azimuth":"12 deg","range":"twenty-two metres"}]}\n```\n'
            "Hope this helps.")
    res = parse(text, "json")
    assert res.status == OK
    assert _objs(res) == [("sedan", 13.0, -9.0, 4), ("sedan", 22.0, 12.0, 2)]


def test_json_truncated_recovers_complete_objects():
    full = render.json_caption(3, [render.CaptionObject("sedan", 13, -9),
                                   render.CaptionObject("pedestrian", 20, 30),
                                   render.CaptionObject("truck", 40, 0)])
    res = parse(full[:-30], "json", top_k=4)
    assert res.status == PARTIAL
    assert [o.cls for o in res.objects] == ["sedan", "pedestrian"]
    assert res.count == 3


def test_json_python_style_and_single_object():
    res = parse("{'objects': [{'class': 'truck', 'azimuth_deg': 5, 'range_m': 30,}]}", "json")
    assert _objs(res) == [("truck", 30.0, 5.0, 3)] and res.status == PARTIAL
    # an empty list in Python quotes means "no objects", not a parse failure
    res = parse("{'objects': []}", "json")
    assert res.status == PARTIAL and res.objects == [] and "Python literal" in res.issues[0]
    assert parse("{'count': 2, 'objects': []}", "json").count == 2
    res = parse('[{"class": "bus", "range_m": 30, "azimuth_deg": -50}]', "json")
    assert _objs(res) == [("truck", 30.0, -50.0, 6)] and res.status == OK


def test_json_count_disagreeing_with_list():
    one = '{"class":"sedan","azimuth_deg":0,"range_m":5}'
    assert parse(f'{{"count":1,"objects":[{one},{one}]}}', "json", 4).status == PARTIAL
    # a count larger than a full top-k list is what a GT caption of a busy scene says
    assert parse(f'{{"count":9,"objects":[{",".join([one] * 4)}]}}', "json", 4).status == OK
    assert parse(f'{{"count":9,"objects":[{one}]}}', "json", 4).status == PARTIAL


def test_json_unknown_class_and_missing_field_are_partial():
    res = parse('{"objects":[{"class":"spaceship","azimuth_deg":0,"range_m":5},'
                '{"class":"sedan","range_m":7}]}', "json")
    assert res.status == PARTIAL and _objs(res) == [("sedan", 7.0, None, None)]


def test_json_empty_and_failures():
    assert parse('{"count":0,"objects":[]}', "json").status == OK
    for junk in ("", "There are 3 objects.", "{", "[[[[" * 5000, "null", '{"a": 1e999}'):
        res = parse(junk, "json")
        assert res.status in (FAILED, PARTIAL) and res.objects == []


def test_prose_numbers_as_words_plurals_synonyms():
    res = parse("There are three objects. Closest: two pedestrians far to the left at thirteen "
                "metres, a car straight ahead at 22.5m.", "prose", top_k=4)
    assert res.status == OK, res.issues
    assert _objs(res) == [("pedestrian", 13.0, None, 0)] * 2 + [("sedan", 22.5, None, 3)]


def test_prose_variants():
    res = parse("I can see 2 objects: a truck on the right at 40 m and a bicycle group "
                "slightly left at 7 m", "prose")
    assert _objs(res) == [("truck", 40.0, None, 5), ("bicycle group", 7.0, None, 2)]
    res = parse("A pedestrian group at 8 m, 20 degrees", "prose")
    assert _objs(res) == [("pedestrian group", 8.0, 20.0, 2)] and res.status == PARTIAL
    assert parse("There are no objects.", "prose").status == OK
    assert parse("There are no objects.", "prose").objects == []


def test_prose_count_disagreement_and_failure():
    res = parse("There is 1 object: a sedan ahead at 5 m, a truck ahead at 9 m.", "prose", 4)
    assert res.status == PARTIAL and len(res.objects) == 2
    assert parse("The road is empty and it is foggy.", "prose").status == FAILED
    assert parse("", "prose").status == FAILED
    assert parse(None, "prose").status == FAILED  # type: ignore[arg-type]


_PIECES = ['{', '}', '[', ']', '"', "'", ':', ',', '"objects"', '"class"', '"range_m"',
           '"azimuth_deg"', '"count"', "sedan", "cars", "two", "thirteen", "metres", " m",
           "far", "left", "right", "slightly", "ahead", "-", "9", "13.5", "1e999", "```json",
           "```", "There are", "objects", "no", "hundred", "and", "\n", "°", "NaN", "−",
           "9" * 400, "pedestrian group", "bus or truck"]


def _mutate(rnd: random.Random, text: str) -> str:
    for _ in range(rnd.randint(1, 6)):
        op, i = rnd.random(), rnd.randint(0, len(text))
        if op < 0.3:
            text = text[:i] + rnd.choice(_PIECES) + text[i:]
        elif op < 0.6:
            text = text[:i] + text[i + rnd.randint(1, 12):]
        elif op < 0.8:
            text = text[:i]
        else:
            text = text[:i] + chr(rnd.randint(0, 0x2FF)) + text[i:]
    return text


def test_parsers_never_raise_on_10000_strings():
    rnd = random.Random(1234)
    seeds = []
    for _ in range(50):
        objs = [render.CaptionObject(rnd.choice(WORDS), rnd.uniform(0, 80), rnd.uniform(-53, 53))
                for _ in range(rnd.randint(0, 5))]
        seeds += [render.prose(len(objs), objs), render.json_caption(len(objs), objs)]
    for n in range(10_000):
        if n % 4 == 0:
            text = "".join(rnd.choice(_PIECES) for _ in range(rnd.randint(0, 30)))
        elif n % 4 == 1:
            text = "".join(chr(rnd.randint(0, 0x2FF)) for _ in range(rnd.randint(0, 80)))
        else:
            text = _mutate(rnd, rnd.choice(seeds))
        for fmt in ("prose", "json"):
            res = parse(text, fmt, top_k=4)
            assert res.status in (OK, PARTIAL, FAILED)
            for o in res.objects:
                assert o.cls in WORDS
                assert o.range_m is None or math.isfinite(o.range_m)
                assert o.sector is None or 0 <= o.sector <= 6


@pytest.mark.parametrize("fmt", ["prose", "json"])
def test_status_failed_has_no_objects(fmt):
    assert parse("lorem ipsum", fmt).objects == []
