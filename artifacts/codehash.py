"""The code part of a recipe key: an AST-normalised hash of a stage module and of every project
module it imports, transitively, found by parsing (never by importing: hashing must not pull
in torch).

Comments never reach the AST and docstrings are stripped, so cosmetic edits keep the key;
any other change to the stage module or to a helper it imports (at top level, inside a
function, or relatively) changes it. Per-file results are cached by (path, mtime_ns, size), so
a no-op run only stats the files.
"""
from __future__ import annotations

import ast
import hashlib
import json
import os
import sys
from pathlib import Path

from .digest import canonical_json

PROJECT_PACKAGES = ("pipeline", "stages", "schemas", "artifacts")
_CACHE_VERSION = 1


class CodeError(Exception):
    """A stage module (or a module it imports) cannot be found or parsed."""


def _strip_docstrings(tree: ast.AST) -> None:
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if (body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)):
                node.body = body[1:] or [ast.Pass()]


def _imported_names(tree: ast.AST, module: str, is_package: bool) -> list[str]:
    """Absolute names of everything the module may import (some are attributes, not modules:
    the caller keeps those that resolve to files)."""
    package = module if is_package else module.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".") if package else []
                if node.level - 1 > len(parts):
                    continue  # beyond the top-level package: Python would fail too
                base_parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base:
                names.add(base)
            names.update(f"{base}.{a.name}" if base else a.name for a in node.names if a.name != "*")
    return sorted(names)


def analyse_source(source: str, module: str, is_package: bool, filename: str) -> tuple[str, list[str]]:
    """(normalised AST hash, imported names) of one module's source."""
    try:
        tree = ast.parse(source, filename=filename)
    except SyntaxError as e:
        raise CodeError(f"{filename}:{e.lineno}: syntax error: {e.msg}") from None
    imports = _imported_names(tree, module, is_package)
    _strip_docstrings(tree)
    digest = hashlib.sha256(ast.dump(tree, include_attributes=False).encode()).hexdigest()
    return digest, imports


class CodeHasher:
    """Computes stage code hashes; optionally persists per-file results in `cache_file`."""

    def __init__(self, cache_file: Path | None = None,
                 packages: tuple[str, ...] = PROJECT_PACKAGES) -> None:
        self.packages = set(packages)
        self.cache_file = cache_file
        self._roots: dict[str, Path | None] = {}
        self._files: dict[str, dict] = {}
        self._dirty = False
        if cache_file is not None and cache_file.is_file():
            try:
                data = json.loads(cache_file.read_text())
                if data.get("version") == _CACHE_VERSION:
                    self._files = data["files"]
            except (ValueError, KeyError, TypeError):
                self._files = {}  # a damaged cache is only a cache: recompute

    # -- module resolution (static, via sys.path) ------------------------------------------
    def _root(self, top: str) -> Path | None:
        if top not in self._roots:
            self._roots[top] = _spec_root(top) or self._scan_root(top)
        return self._roots[top]

    @staticmethod
    def _scan_root(top: str) -> Path | None:
        for entry in sys.path:
            base = Path(entry or os.getcwd())
            # A regular package (or module), as the import system would pick it: a bare
            # directory of the same name (e.g. tests/stages, a namespace portion) is not it.
            if (base / top / "__init__.py").is_file() or (base / f"{top}.py").is_file():
                return base
        return None

    def resolve(self, module: str) -> tuple[Path, bool] | None:
        """(file, is_package) of a project module, or None (not ours, or not a module)."""
        top = module.partition(".")[0]
        if top not in self.packages:
            return None
        root = self._root(top)
        if root is None:
            return None
        base = root.joinpath(*module.split("."))
        if (base / "__init__.py").is_file():
            return base / "__init__.py", True
        if base.with_suffix(".py").is_file():
            return base.with_suffix(".py"), False
        return None

    # -- hashing ----------------------------------------------------------------------------
    def _analyse(self, module: str, path: Path, is_package: bool) -> tuple[str, list[str]]:
        st = path.stat()
        key = str(path)
        hit = self._files.get(key)
        if (hit and hit["mtime_ns"] == st.st_mtime_ns and hit["size"] == st.st_size
                and hit["module"] == module):
            return hit["hash"], hit["imports"]
        digest, imports = analyse_source(path.read_text(encoding="utf-8"), module, is_package,
                                         str(path))
        self._files[key] = {"mtime_ns": st.st_mtime_ns, "size": st.st_size, "module": module,
                            "hash": digest, "imports": imports}
        self._dirty = True
        return digest, imports

    def module_hashes(self, module: str, exclude: tuple[str, ...] = ()) -> dict[str, str]:
        """{module name: normalised hash} over `module` and its transitive project imports,
        including the parent packages' `__init__` modules (they run on import). `exclude`:
        packages or modules left out, with what only they reach (a route of the stage that
        this config does not take; pipeline/registry.py `unread_code`)."""
        return {name: digest for name, (_path, digest) in self._walk(module, exclude).items()}

    def module_files(self, module: str, exclude: tuple[str, ...] = ()) -> dict[str, Path]:
        """{module name: source file} of the same module set (e.g. DVC `deps:`)."""
        return {name: path for name, (path, _digest) in self._walk(module, exclude).items()}

    def _walk(self, module: str, exclude: tuple[str, ...] = ()) -> dict[str, tuple[Path, str]]:
        def excluded(name: str) -> bool:
            return any(name == e or name.startswith(e + ".") for e in exclude)

        if excluded(module):
            raise CodeError(f"stage module {module!r} excludes itself ({', '.join(exclude)})")
        top = module.partition(".")[0]
        packages_before = set(self.packages)
        self.packages.add(top)  # a stage module's own top-level package is project code too
        try:
            if self.resolve(module) is None:
                raise CodeError(f"stage module {module!r} not found on sys.path")
            out: dict[str, tuple[Path, str]] = {}
            todo = [module]
            while todo:
                name = todo.pop()
                if name in out or excluded(name):
                    continue
                found = self.resolve(name)
                if found is None:
                    continue
                digest, imports = self._analyse(name, *found)
                out[name] = (found[0], digest)
                parts = name.split(".")
                todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))
                todo.extend(imports)
            return dict(sorted(out.items()))
        finally:
            self.packages = packages_before

    def save(self) -> None:
        """Persist the per-file cache (atomically; concurrent writers: last one wins)."""
        if not (self._dirty and self.cache_file is not None):
            return
        from .fsutil import atomic_write_text

        try:
            atomic_write_text(self.cache_file, json.dumps({"version": _CACHE_VERSION,
                                                           "files": self._files}))
        except OSError:
            pass  # a read-only store still works, only slower
        self._dirty = False


def combined_hash(modules: dict[str, str]) -> str:
    """One hash over the per-module hashes (what enters the recipe key)."""
    return hashlib.sha256(canonical_json(modules).encode()).hexdigest()


def _spec_root(top: str) -> Path | None:
    """The directory holding top-level package or module `top`, as the import system finds it
    (so an editable install's meta-path finder counts, not only sys.path). Finding the spec of a
    top-level name imports nothing."""
    import importlib.util

    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.has_location:
        return None  # not found, a namespace package, or built-in
    origin = Path(spec.origin)
    return origin.parent.parent if origin.name == "__init__.py" else origin.parent
