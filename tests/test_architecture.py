"""The import graph runs one way: gearshift_env -> baselines -> agents -> gearshift_cli.

Read from the source (every import statement, also those inside functions): the env never
imports the training or optimal-control code, and nothing imports the command line.
"""

from __future__ import annotations

import ast
import warnings
from pathlib import Path

import pytest

from tests.root import ROOT

LAYERS = ("gearshift_env", "baselines", "agents", "gearshift_cli")  # bottom to top


def _imports(path: Path, package: str | None = None) -> set[str]:
    """The top-level packages of the project a module of ``package`` (default: the folder
    under the repository it lies in) imports, relative imports resolved."""
    package = package or path.relative_to(ROOT).parts[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            found.add(package if node.level else (node.module or "").split(".")[0])
    return found & set(LAYERS)


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", LAYERS)
def test_each_package_imports_only_the_packages_below_it(package):
    allowed = set(LAYERS[: LAYERS.index(package) + 1])
    wrong = {
        str(p.relative_to(ROOT)): sorted(_imports(p) - allowed)
        for p in _modules(package)
        if _imports(p) - allowed
    }
    assert not wrong, f"imports against the data flow: {wrong}"


def test_nothing_imports_the_command_line():
    users = [
        str(p.relative_to(ROOT))
        for package in LAYERS[:-1]
        for p in _modules(package)
        if "gearshift_cli" in _imports(p)
    ]
    assert not users and _modules("gearshift_cli"), users


def test_the_reader_sees_relative_and_function_level_imports(tmp_path):
    """The check itself can fail: a relative import and one inside a function are seen."""
    probe = tmp_path / "probe.py"
    probe.write_text("from . import ops\n\ndef f():\n    from agents import train\n")
    assert _imports(probe, "gearshift_env") == {"gearshift_env", "agents"}


def _module_imports(path: Path) -> set[str]:
    """The full names of the project modules ``path`` imports (relative ones resolved)."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    package = parts[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else ()
            found.add(".".join([*base, node.module] if node.module else base))
    return found


def test_the_infrastructure_imports_nothing_of_the_env_above_it():
    """gearshift_env/infra (the store, code keys, code generation, sweeps, the machine) sits
    below the model and the env: it imports nothing of the project outside itself (the env
    package's own ``__init__`` aside)."""
    wrong = {}
    for path in sorted((ROOT / "gearshift_env" / "infra").glob("*.py")):
        outside = {
            m
            for m in _module_imports(path)
            if m.split(".")[0] in LAYERS
            and not m.startswith("gearshift_env.infra")
            and m != "gearshift_env"
        }
        if outside:
            wrong[path.name] = sorted(outside)
    assert not wrong, wrong


def _module_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """Module -> the project modules it imports, function-level imports included; ``from .
    import x`` of a submodule is an edge to the submodule, of a name to its package."""
    files = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names if a.name in files)
            elif isinstance(node, ast.ImportFrom):
                base = here[: len(here) - node.level + 1] if node.level else []
                full = ".".join([*base, node.module] if node.module else base)
                for alias in node.names:
                    sub = f"{full}.{alias.name}"
                    found.update([sub] if sub in files else [full] if full in files else [])
        graph[name] = found - {name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles: strongly connected components of more than one module."""
    reach = {}
    for start in graph:
        seen, todo = set(), list(graph[start])
        while todo:
            m = todo.pop()
            if m not in seen:
                seen.add(m)
                todo.extend(graph.get(m, ()))
        reach[start] = seen
    groups = {frozenset({a, *(b for b in reach[a] if a in reach[b])}) for a in graph}
    return sorted(sorted(g) for g in groups if len(g) > 1)


def test_no_import_cycles_not_even_through_function_level_imports():
    assert not _cycles(_module_graph(ROOT, LAYERS)), _cycles(_module_graph(ROOT, LAYERS))


def test_the_cycle_check_can_fail(tmp_path):
    """A function-level import back into a package is a cycle; a one-way chain is none."""
    pkg = tmp_path / "gearshift_env"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("def f():\n    from .c import x\n")
    (pkg / "c.py").write_text("x = 1\n")
    assert not _cycles(_module_graph(tmp_path, ("gearshift_env",)))
    (pkg / "c.py").write_text("def g():\n    from gearshift_env import a\n")
    cycles = _cycles(_module_graph(tmp_path, ("gearshift_env",)))
    assert cycles == [["gearshift_env.a", "gearshift_env.b", "gearshift_env.c"]]


LAZY = "# lazy:"  # the comment a function-level import of the project's own code carries
MAX_LAZY = 20


def _lazy_imports(root: Path, folders: tuple[str, ...]) -> tuple[int, list[str]]:
    """How many imports of the project's own modules sit inside functions under ``folders``,
    and those without a ``# lazy:`` reason heading their block of imports."""
    count, bare = 0, []
    for path in sorted(p for folder in folders for p in (root / folder).rglob("*.py")):
        lines = path.read_text().splitlines()
        for fn in ast.walk(ast.parse("\n".join(lines), str(path))):
            if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.ImportFrom) and (node.level or node.module):
                    top = "" if node.level else (node.module or "").split(".")[0]
                    names = [top] if top else ["."]
                elif isinstance(node, ast.Import):
                    names = [alias.name.split(".")[0] for alias in node.names]
                else:
                    continue
                if not any(n == "." or n in LAYERS for n in names):
                    continue
                count += 1
                k = node.lineno - 2  # up through the block of imports above it
                while k >= 0 and lines[k].strip().startswith(("from ", "import ")):
                    k -= 1
                if k < 0 or not lines[k].strip().startswith(LAZY):
                    bare.append(f"{path.relative_to(root)}:{node.lineno}")
    return count, bare


def test_imports_sit_at_the_top_unless_a_reason_keeps_them_in_a_function():
    """An import inside a function only for an optional extra (torch, SB3, JAX) or a measured
    import cost, its reason in a ``# lazy:`` comment; at most MAX_LAZY of them."""
    count, bare = _lazy_imports(ROOT, (*LAYERS, "benchmarks", "scripts"))
    assert not bare, f"function-level imports without a '{LAZY}' reason: {bare}"
    assert count <= MAX_LAZY, f"{count} function-level imports of the project's own modules"


def test_the_lazy_import_check_can_fail(tmp_path):
    (tmp_path / "agents").mkdir()
    (tmp_path / "agents" / "m.py").write_text(
        "import json\n\ndef f():\n    from . import x\n\n"
        "def g():\n    # lazy: the rl extra\n    from baselines import y\n    import os\n"
    )
    assert _lazy_imports(tmp_path, ("agents",)) == (2, ["agents/m.py:4"])


def test_the_benchmarks_do_not_import_the_command_line():
    users = [
        p.name
        for p in sorted((ROOT / "benchmarks").glob("*.py"))
        if "gearshift_cli" in _imports(p, "benchmarks")
    ]
    assert not users, users


def test_the_tests_mirror_the_packages():
    """A folder of tests per package; no test module outside them but this one."""
    folders = {p.name for p in (ROOT / "tests").iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders == set(LAYERS)
    loose = {p.name for p in (ROOT / "tests").glob("test_*.py")} - {Path(__file__).name}
    assert not loose, loose


def _long(path: Path, limit: int, root: Path = ROOT) -> list[str]:
    """The functions of a module longer than ``limit`` lines, with their lengths."""
    tree = ast.parse(path.read_text(), str(path))
    return [
        f"{path.relative_to(root)}:{node.name} {node.end_lineno - node.lineno + 1}"
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and (node.end_lineno or node.lineno) - node.lineno + 1 > limit
    ]


# Sizes by job, not by number: a module over 500 lines or a function over 80 (outside
# ``gearshift_env/model``, the model's equations as the paper writes them) is named in the test
# output, to be split where it holds two jobs; only one over twice that fails.
SIZES = {"module": 500, "function": 80}


def _oversized(limit: float) -> list[str]:
    modules = [p for package in (*LAYERS, "benchmarks") for p in _modules(package)]
    large = [
        f"{p.relative_to(ROOT)} {n}"
        for p in modules
        if (n := len(p.read_text().splitlines())) > limit * SIZES["module"]
    ]
    long = [
        f
        for p in modules
        if "model" not in p.relative_to(ROOT).parts
        for f in _long(p, int(limit * SIZES["function"]))
    ]
    return large + long


def test_rooms_stay_small():
    """None of the packages' or the benchmarks' modules or functions twice its size; those
    over it are named (a warning in the test output)."""
    if over := _oversized(1.0):
        warnings.warn(f"over {SIZES}: {', '.join(over)}", stacklevel=1)
    assert not _oversized(2.0), _oversized(2.0)


def test_the_size_check_can_fail(tmp_path):
    """A function of 81 lines is seen as long, one of 80 is not."""
    fake = tmp_path / "probe.py"
    fake.write_text("def f():\n" + "    x = 1\n" * 80 + "\n\ndef g():\n" + "    x = 1\n" * 79)
    assert _long(fake, 80, tmp_path) == ["probe.py:f 81"]
