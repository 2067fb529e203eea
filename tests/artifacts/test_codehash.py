"""AST-normalised code hashes over a module and its transitive project imports."""
from __future__ import annotations

import os
import sys
import textwrap

import pytest

from artifacts.codehash import CodeError, CodeHasher, analyse_source, combined_hash


def h(src: str) -> str:
    return analyse_source(textwrap.dedent(src), "m", False, "m.py")[0]


def test_comments_and_docstrings_do_not_count_logic_does():
    base = h('''
        def f(x):
            return x + 1
    ''')
    assert h('''
        """Module doc."""
        # a comment
        def f(x):  # trailing
            """Function doc."""
            return x + 1
    ''') == base
    assert h('''
        def f(x):
            return x + 2
    ''') != base


def test_imports_found_everywhere_including_functions_and_relative():
    _, imports = analyse_source(textwrap.dedent('''
        import os
        from . import sib
        from .. import up
        from .deep.mod import thing
        def g():
            from pkg2.other import z
            import pkg3.y as y
    '''), "pkg.sub.m", False, "m.py")
    for name in ("os", "pkg.sub.sib", "pkg.up", "pkg.sub.deep.mod", "pkg.sub.deep.mod.thing",
                 "pkg2.other", "pkg2.other.z", "pkg3.y"):
        assert name in imports


@pytest.fixture
def proj(tmp_path, monkeypatch):
    pkg = tmp_path / "hx"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "stage.py").write_text("from .sub import a\n\ndef run():\n    from hx import b\n    return a.f() + b.g()\n")
    (pkg / "sub" / "a.py").write_text("def f():\n    return 1\n")
    (pkg / "b.py").write_text("import json\nfrom schemas.base import Section\n\ndef g():\n    return 2\n")
    (pkg / "unused.py").write_text("x = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    return pkg


def test_transitive_module_set(proj):
    mods = CodeHasher().module_hashes("hx.stage")
    assert set(mods) == {"hx", "hx.stage", "hx.sub", "hx.sub.a", "hx.b", "schemas",
                         "schemas.base"}


def test_helper_edit_changes_only_that_module(proj):
    before = CodeHasher().module_hashes("hx.stage")
    (proj / "sub" / "a.py").write_text("def f():\n    return 3\n")
    after = CodeHasher().module_hashes("hx.stage")
    assert [m for m in before if before[m] != after[m]] == ["hx.sub.a"]
    assert combined_hash(before) != combined_hash(after)


def test_cache_by_mtime_and_size_survives_processes(proj, tmp_path):
    cache = tmp_path / "cache.json"
    hasher = CodeHasher(cache)
    first = hasher.module_hashes("hx.stage")
    hasher.save()
    assert cache.is_file()
    again = CodeHasher(cache)
    assert again.module_hashes("hx.stage") == first and not again._dirty
    p = proj / "b.py"
    st = p.stat()
    p.write_text(p.read_text().replace("2", "5"))
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 10**6))
    assert CodeHasher(cache).module_hashes("hx.stage")["hx.b"] != first["hx.b"]


def test_errors_name_the_file(proj):
    with pytest.raises(CodeError, match="not found"):
        CodeHasher().module_hashes("hx.nope")
    (proj / "b.py").write_text("def g(:\n")
    with pytest.raises(CodeError, match=r"b\.py:1: syntax error"):
        CodeHasher().module_hashes("hx.stage")


def test_never_imports(proj):
    (proj / "b.py").write_text("raise SystemExit('imported!')\n")
    CodeHasher().module_hashes("hx.stage")
    assert "hx.b" not in sys.modules


def test_an_excluded_package_and_what_only_it_reaches_leave_the_set(proj):
    # hx.stage reaches hx.b (and through it schemas.base) only inside run(); hx.sub stays
    mods = CodeHasher().module_hashes("hx.stage", exclude=("hx.b",))
    assert set(mods) == {"hx", "hx.stage", "hx.sub", "hx.sub.a"}
    assert set(CodeHasher().module_hashes("hx.stage", exclude=("hx.sub",))) == {
        "hx", "hx.stage", "hx.b", "schemas", "schemas.base"}
    with pytest.raises(CodeError, match="excludes itself"):
        CodeHasher().module_hashes("hx.stage", exclude=("hx",))
