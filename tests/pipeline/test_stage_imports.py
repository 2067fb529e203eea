"""Stage modules import libraries, never each other (GUIDE: dependencies point one way): a stage's
code hash covering another stage's module would make editing a downstream stage change an
upstream key (issue 14: `siglip_prior` once imported `stages.teacher`)."""
from __future__ import annotations

import pytest

from artifacts.codehash import CodeHasher
from pipeline.registry import DEFAULT_TABLE

STAGE_MODULES = {s.module for s in DEFAULT_TABLE.stages}


@pytest.mark.parametrize("spec", DEFAULT_TABLE.stages, ids=lambda s: s.name)
def test_no_stage_code_hash_covers_another_stage_module(spec, tmp_path):
    covered = set(CodeHasher(tmp_path / "code.json").module_hashes(spec.module))
    assert spec.module in covered
    others = sorted(covered & (STAGE_MODULES - {spec.module}))
    assert not others, f"{spec.module} imports stage module(s) {others}: move the shared code " \
                       f"into a library package (stages/vlm, stages/training, stages/common, ...)"


def test_the_check_sees_a_stage_that_imports_another(tmp_path, monkeypatch):
    pkg = tmp_path / "fx"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "up.py").write_text("def run():\n    from fx.down import helper\n    return helper()\n")
    (pkg / "down.py").write_text("def helper():\n    return 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    covered = set(CodeHasher(tmp_path / "code.json").module_hashes("fx.up"))
    assert "fx.down" in covered
