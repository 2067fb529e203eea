"""bench/oracle_tokens.py's tokens state the caption's objects, one per token, and nothing else
(decision 0232)."""
from __future__ import annotations

import pytest
import torch
from bench_module import load_bench


def _bench():
    return load_bench("oracle_tokens")


def _caption(*objects):
    items = ",".join(f'{{"class":"{c}","azimuth_deg":{a},"range_m":{r}}}' for c, a, r in objects)
    return f'{{"count":{len(objects)},"objects":[{items}]}}'


def test_each_caption_object_is_one_token_of_the_given_norm():
    bench = _bench()
    caps = [_caption(("sedan", 12, 30), ("pedestrian", -20, 8)), _caption(("sedan", 13, 31)),
            _caption(("sedan", -30, 31)), '{"count":0,"objects":[]}']
    x = bench.oracle_tokens(caps, (4, 16, 32), norm=3.0, top_k=4, azimuth="bins")
    assert x.shape == (4, 16, 32)
    assert x[0, :2].norm(dim=-1).tolist() == pytest.approx([3.0, 3.0], rel=1e-5)
    assert not x[0, 2:].any() and not x[3].any()              # no object: a zero token
    assert torch.equal(x[0, 0], x[1, 0])                      # the same bins: the same token
    assert not torch.allclose(x[1, 0], x[2, 0])               # another azimuth bin: another
    linear = bench.oracle_tokens(caps, (4, 16, 32), norm=3.0, top_k=4, azimuth="linear")
    assert not torch.allclose(linear[0, 0], linear[1, 0])     # linear: every degree moves it


def test_the_grid_layout_puts_each_object_in_its_cell():
    bench = _bench()
    assert bench.grid_cell(5.0, 40.0, 16) == 0                 # near, far left: the first cell
    assert bench.grid_cell(75.0, -40.0, 16) == 15              # far, far right: the last
    assert bench.grid_cell(25.0, 5.0, 16) == 5                 # second row, second column
    caps = [_caption(("sedan", 5, 25), ("sedan", 6, 26), ("pedestrian", -40, 75))]
    x = bench.oracle_tokens(caps, (1, 16, 32), norm=2.0, top_k=4, azimuth="bins", layout="grid")
    assert [i for i in range(16) if x[0, i].any()] == [5, 15]  # two objects share cell 5
    assert x[0, 5].norm().item() == pytest.approx(2.0, rel=1e-5)
