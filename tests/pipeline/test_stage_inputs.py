"""Each stage's typed input view (`Inputs` in its module, stages/common/inputs.py) agrees with
the registry under every profile and the switches that change a stage's inputs: the registry
gives it nothing it does not declare and everything it requires, a per-sequence input names the
splits the stage reads of it, and the stage's code subscripts no input it does not declare."""
from __future__ import annotations

import ast
import importlib
import inspect
import typing

from typing import Annotated, TypedDict

import pytest

from artifacts.codehash import CodeHasher
from artifacts.view import Artifact
from pipeline.config import load_config
from pipeline.plan import plan
from pipeline.registry import DEFAULT_TABLE
from stages.common.inputs import Reads, declared_inputs

PROFILES = ["demo", "paper", "test"]
SWITCHES = [[], ["detect.enabled=true"], ["detect.enabled=false", "finetune.encoder=radar"],
            ["detect.enabled=true", "finetune.encoder=radar_detections"], ["lm_prior.vision=true"],
            ["score.split=val", "detect.enabled=true"], ["siglip_prior.enabled=false"],
            ["lm_prior.enabled=false"]]
ENTRY_POINTS = ("run", "partitions", "run_partition", "run_partitions", "finalize")


def inputs_type(module):
    """The `Inputs` TypedDict of a stage module, as its entry points annotate `inputs`."""
    types = set()
    for name in ENTRY_POINTS:
        fn = getattr(module, name, None)
        if fn is not None and "inputs" in inspect.signature(fn).parameters:
            types.add(typing.get_type_hints(fn)["inputs"])
    assert len(types) == 1, f"{module.__name__}: entry points annotate inputs as {types}"
    (t,) = types
    assert typing.is_typeddict(t), f"{module.__name__}: inputs is {t}, not a TypedDict view"
    return t


def view_problems(name, p, plans, declared, cfg) -> list[str]:
    """What is wrong between a stage's declared view and its plan under one config."""
    out = []
    given = set(p.inputs)
    for i in given - set(declared):
        out.append(f"{name}: the registry gives {i!r}, which its Inputs does not declare")
    for d in declared.values():
        if d.required and d.name not in given:
            out.append(f"{name}: Inputs requires {d.name!r}, which the registry does not give")
    for i in given & set(declared):
        per_seq = plans[i].spec.per_sequence
        if per_seq and declared[i].reads is None:
            out.append(f"{name}: {i!r} is per-sequence: declare Reads(...) for it")
        if not per_seq and declared[i].reads is not None:
            out.append(f"{name}: {i!r} has no sequences to read: drop its Reads")
        if per_seq and declared[i].reads is not None and not p.spec.per_sequence:
            reads = set(p.spec.reads(cfg))
            if not reads <= set(declared[i].reads):
                out.append(f"{name}: reads {sorted(reads)} of {i!r}, Inputs says "
                           f"{list(declared[i].reads)}")
    return out


def subscripted(module) -> set[str]:
    """Literal input names a module reads: inputs["x"], inputs.get("x"), "x" in inputs."""
    tree = ast.parse(inspect.getsource(module))
    names = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Subscript) and isinstance(n.value, ast.Name) \
                and n.value.id == "inputs" and isinstance(n.slice, ast.Constant):
            names.add(n.slice.value)
        elif isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) \
                and isinstance(n.func.value, ast.Name) and n.func.value.id == "inputs" \
                and n.func.attr == "get" and n.args and isinstance(n.args[0], ast.Constant):
            names.add(n.args[0].value)
        elif isinstance(n, ast.Compare) and isinstance(n.left, ast.Constant) \
                and any(isinstance(op, (ast.In, ast.NotIn)) for op in n.ops) \
                and any(isinstance(c, ast.Name) and c.id == "inputs" for c in n.comparators):
            names.add(n.left.value)
    return names


@pytest.fixture(scope="module")
def hasher():
    return CodeHasher(None)


@pytest.mark.parametrize("profile", PROFILES)
def test_every_stage_view_matches_the_registry(hasher, profile):
    seen, problems = set(), []
    for sets in SWITCHES:
        cfg = load_config(profile, sets).config
        plans = plan(cfg, DEFAULT_TABLE, hasher)
        for name, p in plans.items():
            declared = declared_inputs(inputs_type(importlib.import_module(p.spec.module)))
            problems += [f"{x} (-c {profile} {' '.join(sets)})"
                         for x in view_problems(name, p, plans, declared, cfg)]
            seen.add(name)
    assert not problems, "\n".join(problems)
    assert {"ingest", "align", "score"} <= seen


@pytest.mark.parametrize("spec", DEFAULT_TABLE.stages, ids=lambda s: s.name)
def test_a_stage_reads_no_input_it_does_not_declare(spec):
    module = importlib.import_module(spec.module)
    declared = set(declared_inputs(inputs_type(module)))
    extra = subscripted(module) - declared
    assert not extra, f"{spec.module} reads inputs {sorted(extra)} its Inputs does not declare"


def test_the_check_sees_a_missing_or_wrong_declaration(hasher):
    class TooLittle(TypedDict):
        ingest: Annotated[Artifact, Reads("train")]      # align reads train+val

    class TooMuch(TypedDict):
        ingest: Annotated[Artifact, Reads("train", "val")]
        project: Annotated[Artifact, Reads("train", "val")]
        teacher: Annotated[Artifact, Reads("train", "val")]
        finetune: Artifact                               # required, never given

    cfg = load_config("test", []).config
    plans = plan(cfg, DEFAULT_TABLE, hasher)
    little = view_problems("align", plans["align"], plans, declared_inputs(TooLittle), cfg)
    assert any("gives 'project'" in x for x in little)
    assert any("reads ['train', 'val'] of 'ingest'" in x for x in little)
    much = view_problems("align", plans["align"], plans, declared_inputs(TooMuch), cfg)
    assert any("requires 'finetune'" in x for x in much)
    with pytest.raises(ValueError, match="unknown split"):
        Reads("tset")
