"""A simulating profile writes every sequence its split names: a sequence listed in
`ingest.split` but not simulated would only be warned about at ingest ("in no root"), and the
demo's test set would silently shrink to the paper's four sequences."""
from __future__ import annotations

import pytest

from pipeline.config import load_config
from schemas.simulate import simulated_sequences


@pytest.mark.parametrize("profile", ["demo", "test"])
def test_simulate_writes_every_split_sequence(profile):
    cfg = load_config(profile).config
    if cfg.ingest.source != "sim":
        pytest.skip("profile does not simulate")
    split = cfg.ingest.split
    wanted = set(split.train) | set(split.val) | set(split.test)
    assert wanted <= set(simulated_sequences(cfg.simulate)), \
        sorted(wanted - set(simulated_sequences(cfg.simulate)))


def test_demo_test_split_has_three_sequences_per_test_weather():
    from stages.kradar.scene import conditions

    cfg = load_config("demo").config
    weathers = [conditions(seq, cfg.simulate.seed).weather for seq in cfg.ingest.split.test]
    for w in ("normal", "fog", "lightsnow", "heavysnow"):
        assert weathers.count(w) >= 3, (w, weathers)
