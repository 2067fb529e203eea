"""Values checked at load (issue 17): every numeric config field of every profile, found by
walking the schema (so fields added later are swept too), is set to 0, -1 and a huge value
through the same `-s` overrides the CLI applies; each value must be rejected by `load_config`
naming the key, unless LEGIT below says the field takes it. A new field without bounds fails here.
A few of them also go through the real CLI: exit 1, the key named, no traceback."""
from __future__ import annotations

import copy
import functools
import os
import subprocess
import sys
import typing
from pathlib import Path

import pytest
from pydantic import BaseModel

from pipeline import config as config_module
from pipeline.config import load_config
from pipeline.errors import ConfigError
from schemas.config import PipelineConfig

REPO = Path(__file__).resolve().parents[2]
PROFILES = ("demo", "paper", "test")
HUGE = 10**12
SWEEP = (0, -1, HUGE)

# Values that are legitimate for a field, so the sweep expects them accepted (and checks it).
# A key written with `*` matches that leaf name in every section.
LEGIT: dict[str, set[int]] = {
    "*.seed": {0},                        # seeds start at 0
    "align.workers": {0},                 # 0: data loading in the training process
    "align.position_weight": {0},         # 0: no position loss (the paper's Stage 1)
    "*.weight_decay": {0},                # 0: no weight decay
    "*.warmup_frac": {0},                 # 0: no warm-up
    "siglip_prior.invariance": {0},       # 0: one view, no two-view term
    "lm_prior.holdout": {0},              # 0: no held-out scenes (no own/shuffled-image loss)
    "lm_prior.text_fraction": {0},        # 0: image-caption batches only
    "finetune.lora_dropout": {0},         # 0: no dropout
    "finetune.length_group": {0},         # 0: plain shuffle
    "finetune.gt_statements": {0},        # 0: the head's tokens only
    "score.bootstrap": {0},               # 0: no confidence intervals
    "score.qualitative_per_weather": {0},  # 0: no qualitative figure rows
    "ingest.dz_m": {0, -1},               # radar height above LiDAR in m: DPFT uses 0; below is < 0
    "detect.dropout": {0},                # 0: no dropout
    "detect.class_balance": {0},          # 0: every class weighted 1
    "detect_predict.score_threshold": {0},  # 0: every detection makes the caption
    "detect.target_min_z": {0, -1},       # a row z-score: 0 = the row's train mean
    "detect_predict.min_box_score": {0},  # 0: every query goes to boxes.jsonl
}


def _legit(key: str) -> set[int]:
    leaf = key.rpartition(".")[2].split("[")[0]
    return LEGIT.get(key.split("[")[0], set()) | LEGIT.get(f"*.{leaf}", set())


def _unwrap(annotation: typing.Any) -> list[typing.Any]:
    """The non-None members of an Optional/Annotated annotation."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _unwrap(typing.get_args(annotation)[0])
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return [m for a in typing.get_args(annotation) if a is not type(None) for m in _unwrap(a)]
    return [annotation]


def _is_number(t: typing.Any) -> bool:
    if t in (int, float):
        return True
    if typing.get_origin(t) is typing.Literal:
        return all(isinstance(v, (int, float)) and not isinstance(v, bool)
                   for v in typing.get_args(t))
    return typing.get_origin(t) is typing.Annotated and _is_number(typing.get_args(t)[0])


def numeric_fields(model: type[BaseModel], prefix: str = "") -> list[tuple[str, str, int]]:
    """(dotted key, shape, width) of every numeric leaf: shape 'scalar', 'tuple' (width items)
    or 'list' (of numbers)."""
    out = []
    for name, info in model.model_fields.items():
        key = f"{prefix}{name}"
        for t in _unwrap(info.annotation):
            origin, args = typing.get_origin(t), typing.get_args(t)
            if isinstance(t, type) and issubclass(t, BaseModel):
                out += numeric_fields(t, f"{key}.")
            elif _is_number(t):
                out.append((key, "scalar", 1))
            elif origin is tuple and args and all(_is_number(a) for a in args):
                out.append((key, "tuple", len(args)))
            elif origin is list and args and _is_number(args[0]):
                out.append((key, "list", 1))
    return out


def _current(cfg: BaseModel, key: str) -> typing.Any:
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def _cases(profile: str) -> list[tuple[str, str, int]]:
    """(override, key named in the error, value) for every numeric leaf of the profile."""
    cfg = load_config(profile).config
    cases = []
    for key, shape, width in numeric_fields(PipelineConfig):
        for v in SWEEP:
            if shape == "scalar":
                cases.append((f"{key}={v}", key, v))
            elif shape == "list":
                cases.append((f"{key}=[{v}]", f"{key}[0]", v))
            else:
                base = list(_current(cfg, key))
                for i in range(width):
                    items = base[:i] + [v] + base[i + 1:]
                    cases.append((f"{key}=[{', '.join(map(str, items))}]", f"{key}[{i}]", v))
    return cases


def test_the_sweep_sees_every_section():
    keys = {k for k, _, _ in numeric_fields(PipelineConfig)}
    assert {"finetune.epochs", "finetune.batch_size", "align.lr", "teacher.grid",
            "siglip_prior.vision.image_size", "ingest.split.val", "simulate.sequences"} <= keys
    sections = {k.split(".")[0] for k in keys}
    assert sections >= set(PipelineConfig.model_fields) - {"profile"}


@pytest.mark.parametrize("profile", PROFILES)
def test_every_bad_numeric_value_is_rejected_at_load_naming_the_key(profile, monkeypatch):
    # Parse each profile's YAML once (50 ms for demo.yaml); overrides and validation still run
    # through load_config for every case.
    parsed = functools.lru_cache(config_module.read_yaml)
    monkeypatch.setattr(config_module, "read_yaml", lambda p: copy.deepcopy(parsed(p)))
    accepted, unnamed, legit_rejected = [], [], []
    for override, key, value in _cases(profile):
        try:
            load_config(profile, [override])
        except ConfigError as e:
            if value in _legit(key):
                legit_rejected.append(f"{override}: {e}")
            elif f"config key '{key}'" not in str(e) or f"-s {override}" not in str(e):
                unnamed.append(f"{override}: {e}")
            continue
        if value not in _legit(key):
            accepted.append(override)
    assert not accepted, f"{profile}: accepted without a bound (add Field constraints, or " \
                         f"document the value in LEGIT): {accepted}"
    assert not unnamed, f"{profile}: rejected without naming the key: {unnamed}"
    assert not legit_rejected, f"{profile}: LEGIT values rejected: {legit_rejected}"


def test_nan_and_infinity_are_rejected():
    for value in (".nan", ".inf"):
        with pytest.raises(ConfigError, match="config key 'align.lr'"):
            load_config("test", [f"align.lr={value}"])


@pytest.mark.parametrize("override", ["finetune.epochs=0", "finetune.batch_size=0",
                                      "align.epochs=-1", "siglip_prior.holdout=64"])
def test_the_cli_rejects_bad_values_before_running(override, tmp_path):
    env = {**os.environ, "PIPELINE_PROGRESS": "0", "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-m", "pipeline", "run", "-c", "test", "-s", override,
                           "--store", str(tmp_path / "store")], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    assert f"-s {override}: config key '{override.split('=')[0].rsplit('.', 1)[0]}" \
        in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "store").exists()  # nothing ran, nothing was written
