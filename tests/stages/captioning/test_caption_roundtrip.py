"""parse(render(objects)) recovers what the caption says, in both formats (hypothesis)."""
from __future__ import annotations

import json

from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.captions import CaptionsConfig, ProseTemplates as SchemaTemplates
from stages.captioning import render, sectors
from stages.captioning.parse import OK, parse
from stages.captioning.vocab import CLASS_WORDS

kradar_object = st.fixed_dictionaries({
    "class": st.sampled_from(sorted(CLASS_WORDS)),
    "range_m": st.floats(0.5, 80.0, allow_nan=False),
    "azimuth_deg": st.floats(-53.0, 53.0, allow_nan=False),
})
frames = st.lists(kradar_object, max_size=9)


def _caption(objs, top_k):
    count, sel = render.select(objs, top_k=top_k)
    return count, sel


@settings(max_examples=150, deadline=None)
@given(frames, st.integers(1, 6))
def test_json_roundtrip(objs, top_k):
    count, sel = _caption(objs, top_k)
    res = parse(render.json_caption(count, sel), "json", top_k)
    assert res.status == OK, res.issues
    assert res.count == count
    assert [o.cls for o in res.objects] == [o.cls for o in sel]
    for got, want in zip(res.objects, sel):
        assert abs(got.range_m - want.range_m) <= 0.5
        assert abs(got.azimuth_deg - want.azimuth_deg) <= 0.5


@settings(max_examples=150, deadline=None)
@given(frames, st.integers(1, 6))
def test_prose_roundtrip(objs, top_k):
    count, sel = _caption(objs, top_k)
    res = parse(render.prose(count, sel), "prose", top_k)
    assert res.status == OK, res.issues
    assert res.count == count
    assert [o.cls for o in res.objects] == [o.cls for o in sel]
    for got, want in zip(res.objects, sel):
        assert abs(got.range_m - want.range_m) <= 0.5
        assert got.sector == want.sector


@settings(max_examples=60, deadline=None)
@given(frames)
def test_prose_roundtrip_custom_template(objs):
    t = render.ProseTemplates(one="Only one: {objects}.",
                              many="{count} objects; nearest {objects}.",
                              object="{cls} at {range} metres, {bearing}", separator="; ")
    count, sel = _caption(objs, 4)
    res = parse(render.prose(count, sel, t), "prose", 4)
    assert [(o.cls, o.sector) for o in res.objects] == [(o.cls, o.sector) for o in sel]
    assert [o.range_m for o in res.objects] == [render.half_up(o.range_m) for o in sel]


def test_paper_sentence_and_json():
    objs = [{"class": "Sedan", "range_m": 22.2, "azimuth_deg": 25.0},
            {"class": "Sedan", "range_m": 12.8, "azimuth_deg": -9.4},
            {"class": "Bus or Truck", "range_m": 40.0, "azimuth_deg": 0.0},
            {"class": "Pedestrian", "range_m": 81.0, "azimuth_deg": 0.0},   # beyond 80 m
            {"class": "Pedestrian", "range_m": 5.0, "azimuth_deg": 60.0}]   # outside ±53°
    count, sel = render.select(objs, top_k=4)
    assert render.prose(count, sel) == ("There are 3 objects. Closest: a sedan slightly to the "
                                        "right at 13 m, a sedan to the left at 22 m, a truck "
                                        "ahead at 40 m.")
    assert json.loads(render.json_caption(count, sel, with_count=False)) == {"objects": [
        {"class": "sedan", "azimuth_deg": -9, "range_m": 13},
        {"class": "sedan", "azimuth_deg": 25, "range_m": 22},
        {"class": "truck", "azimuth_deg": 0, "range_m": 40}]}
    assert render.prose(0, []) == "There are no objects."
    assert render.prose(1, sel[:1]) == "There is 1 object: a sedan slightly to the right at 13 m."
    # count covers all FOV objects, the list only the closest top_k
    count, sel = render.select(objs * 3, top_k=4)
    assert (count, len(sel)) == (9, 4)


def test_sectors_split_fov_equally_positive_left():
    assert sectors.sector_of(53) == 0 and sectors.sector_of(-53) == 6
    assert sectors.sector_of(0) == 3
    assert sectors.sector_of([40, 30, 10, -10, -30, -40]).tolist() == [0, 1, 2, 4, 5, 6]
    edges = [53 - k * sectors.WIDTH_DEG for k in range(8)]
    assert abs(edges[-1] + 53) < 1e-9 and abs(sectors.WIDTH_DEG - 15.142857) < 1e-5
    assert [sectors.sector_of(sectors.centre_of(i)) for i in range(7)] == list(range(7))


def test_schema_template_defaults_match_renderer():
    assert SchemaTemplates().model_dump() == render.ProseTemplates().__dict__
    import pytest
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="unknown placeholder"):
        CaptionsConfig(prose={"object": "{cls} {bearing} at {distance} m"})
    with pytest.raises(ValidationError, match="must use"):
        CaptionsConfig(prose={"object": "{cls} {bearing}"})
