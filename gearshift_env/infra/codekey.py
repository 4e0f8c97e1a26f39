"""Keys of results computed by code: a hash of every module a result depends on.

``code_digest("baselines.ocp")`` hashes the import closure of a module within this project's
packages (``gearshift_env``, ``baselines``, ``agents``), found from the code itself: every
``import`` and ``from ... import`` anywhere in a module (inside functions too), the packages
that contain it, followed transitively. Each module counts by its syntax tree without
docstrings, so editing a comment, a docstring or the layout keeps every key, and any other edit
of any module in the closure changes it. Third-party code counts by the versions recorded
beside a result, not here.
"""

from __future__ import annotations

import ast
import functools
import hashlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the checkout: the packages side by side


def _packages(root: Path) -> tuple[str, ...]:
    """The project's top-level packages: the folders of ``root`` with an ``__init__.py``
    (the test suite's helpers aside)."""
    return tuple(
        sorted(
            p.name for p in root.iterdir() if (p / "__init__.py").is_file() and p.name != "tests"
        )
    )


PACKAGES = _packages(ROOT)

__all__ = ["PACKAGES", "ROOT", "code_digest", "import_closure", "module_file"]


def module_file(name: str) -> Path | None:
    """The source file of a project module (a package's ``__init__.py``), or None."""
    if name.split(".")[0] not in PACKAGES:
        return None
    base = ROOT.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Project modules that ``path`` imports (candidates; unresolvable names are dropped)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(p for p in base_parts if p)
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module or ""
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)  # submodules
    out = set()
    for mod in found:
        parts = mod.split(".")
        for k in range(1, len(parts) + 1):  # importing a.b.c runs a and a.b too
            prefix = ".".join(parts[:k])
            if module_file(prefix) is not None:
                out.add(prefix)
    return out


def import_closure(*modules: str) -> list[str]:
    """The project modules that ``modules`` import, directly or not (themselves included)."""
    todo, seen = list(modules), set()
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        path = module_file(mod)
        if path is None:
            raise ValueError(f"{mod!r} is not a module of this project")
        seen.add(mod)
        todo.extend(_imports(path) - seen)
    return sorted(seen)


def _code_of(source: str) -> str:
    """A module's code without comments, docstrings or layout (its syntax tree)."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]  # type: ignore[attr-defined]
    return ast.dump(tree)


@functools.cache
def code_digest(*modules: str) -> str:
    """SHA-256 of the code of the import closure of ``modules`` (computed once per process)."""
    h = hashlib.sha256()
    for mod in import_closure(*modules):
        path = module_file(mod)
        assert path is not None
        h.update(mod.encode() + b"\0" + _code_of(path.read_text()).encode() + b"\0")
    return h.hexdigest()
