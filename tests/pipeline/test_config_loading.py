"""Config loading: profiles, `-s` overrides parsed as YAML, errors that name key and place."""
from __future__ import annotations

import pytest

from pipeline.config import load_config
from pipeline.errors import ConfigError
from schemas.config import PipelineConfig


def test_demo_profile_is_the_default_and_spells_out_the_schema_defaults():
    loaded = load_config()
    assert loaded.config.captions.top_k == 4 and loaded.config.ingest.source == "sim"
    # Every key written in demo.yaml equals the schema default.
    assert loaded.config == PipelineConfig(profile="demo")


def test_paper_profile_points_at_real_data():
    from pipeline.config import PROFILES

    cfg = load_config(PROFILES / "paper.yaml").config
    assert cfg.ingest.source == "kradar" and cfg.ingest.roots == ["/data/kradar"]
    assert (cfg.vlm.hidden_size, cfg.vlm.dtype) == (2048, "bfloat16")


def test_overrides_are_yaml():
    cfg = load_config(None, ["ingest.roots=[/a, /b]", "captions.top_k=3",
                             "score.predictions=null", "remote=/tmp/r"])
    assert cfg.config.ingest.roots == ["/a", "/b"] and cfg.config.captions.top_k == 3
    assert cfg.remote == "/tmp/r"


def test_typo_names_key_and_nearest_valid_key():
    with pytest.raises(ConfigError) as e:
        load_config(None, ["captions.topk=3"])
    assert str(e.value) == ("-s captions.topk=3: unknown config key 'captions.topk' "
                            "(did you mean 'captions.top_k'?)")


def test_yaml_errors_carry_file_and_line(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("captions:\n  format: json\n  top_k: four\ncaptoins:\n  x: 1\n")
    with pytest.raises(ConfigError) as e:
        load_config(f)
    msg = str(e.value)
    assert f"{f}:3: config key 'captions.top_k'" in msg and "'four'" in msg
    assert f"{f}:4: unknown config key 'captoins' (did you mean 'captions'?)" in msg
    f.write_text("captions: [unclosed\n")
    with pytest.raises(ConfigError, match=r"c\.yaml:2: invalid YAML"):
        load_config(f)
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "missing.yaml")


def test_bad_override_syntax():
    with pytest.raises(ConfigError, match="expected key.path=value"):
        load_config(None, ["captions.top_k"])
    with pytest.raises(ConfigError, match="'captions.top_k' is a value, not a section"):
        load_config(None, ["captions.top_k.x=1"])
