"""House rules, checked on the source with ``ast``: no import cycles, modules of a few
hundred lines, no private names used across modules, no test importing another test, no
array copied into a slice inside a numba kernel.

Every import counts, also one inside a function: a deferred import hides a
cycle from Python's start-up but not from a reader.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("calib", "sim", "experiments")
#: Most lines a module of the packages may have (docs/GUIDE.md, "The house rules": "≤ ~400").
MAX_LINES = 400


@functools.cache
def parsed(path: Path) -> ast.Module:
    """The syntax tree of ``path``, parsed once for every check of this module."""
    return ast.parse(path.read_text(encoding="utf-8"))


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def suite_modules(folder: str = "tests") -> dict[str, Path]:
    return {module_name(p): p for p in sorted((ROOT / folder).rglob("*.py"))}


def _absolute(node: ast.ImportFrom, name: str, path: Path) -> str:
    """The absolute module of ``from <node.module> import ...`` inside module ``name``."""
    if not node.level:
        return node.module or ""
    base = name.split(".")
    if path.name != "__init__.py":
        base = base[:-1]
    base = base[:len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def imports(name: str, path: Path, known) -> list[tuple[str, list[str], int]]:
    """``(target module, imported names, line)`` of every import of a known module."""
    out = []
    for node in ast.walk(parsed(path)):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names if a.name in known]
        elif isinstance(node, ast.ImportFrom):
            mod = _absolute(node, name, path)
            for a in node.names:
                sub = f"{mod}.{a.name}"
                if sub in known:                   # ``from pkg import submodule``
                    out.append((sub, [], node.lineno))
                elif mod in known:
                    out.append((mod, [a.name], node.lineno))
    return out


def import_graph() -> dict[str, set[str]]:
    mods = package_modules()
    return {m: {t for t, _, _ in imports(m, p, mods) if t != m} for m, p in mods.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                return stack[stack.index(t):] + [t]
            if t not in state and (c := visit(t)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


def test_finds_a_planted_cycle():
    """The checker itself: a three-module cycle is found, a chain is not."""
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def _compiled(fn: ast.FunctionDef) -> bool:
    # decorated with numba's njit or jit, called or not, by any path (numba.njit, njit)
    for d in fn.decorator_list:
        d = d.func if isinstance(d, ast.Call) else d
        if (d.attr if isinstance(d, ast.Attribute) else getattr(d, "id", "")) in ("njit", "jit"):
            return True
    return False


def slice_copies(tree: ast.Module) -> list[tuple[str, int]]:
    """(kernel, line) of each ``a[i:j] = b`` (or ``+=``) inside a numba-compiled function
    whose ``b`` is not a constant (``np.nan``, ``0.0``, ``-1``): numba compiles such a slice
    assignment with its shape-mismatch message, string formatting included, 2-3 s of a
    fresh clone's set-up each (docs/GUIDE.md; benchmarks/bench_compile.py)."""
    found = []
    for fn in ast.walk(tree):
        if not isinstance(fn, ast.FunctionDef) or not _compiled(fn):
            continue
        for node in ast.walk(fn):
            targets = (node.targets if isinstance(node, ast.Assign) else
                       [node.target] if isinstance(node, ast.AugAssign) else [])
            value = getattr(node, "value", None)
            constant = isinstance(value, ast.Constant | ast.Attribute) or (
                isinstance(value, ast.UnaryOp) and isinstance(value.operand, ast.Constant))
            for t in targets:
                index = t.slice if isinstance(t, ast.Subscript) else None
                parts = index.elts if isinstance(index, ast.Tuple) else [index]
                if any(isinstance(p, ast.Slice) for p in parts) and not constant:
                    found.append((fn.name, node.lineno))
    return found


def test_finds_a_planted_slice_copy():
    """The checker itself: an array into a slice is found, in either form of the decorator,
    with a 2-D index too; a scalar into a slice, element copies and Python code are not."""
    src = """
import numba
import numpy as np
from numba import njit

@numba.njit(cache=True)
def a(out, x, k):
    out[k:k + x.size] = x
    out[0, 1:] += x

@njit
def b(out, x):
    out[1:3] = np.nan
    out[:2] = -1
    for i in range(x.size):
        out[i + 1] = x[i]

def c(out, x):
    out[1:] = x
"""
    assert slice_copies(ast.parse(src)) == [("a", 8), ("a", 9)]


def test_no_array_copied_into_a_slice_in_a_kernel():
    found = {m: s for m, p in package_modules().items()
             if (s := slice_copies(parsed(p)))}
    assert not found, f"slice assignments of arrays in numba kernels: {found}"


def test_modules_are_a_few_hundred_lines():
    long = {m: n for m, p in package_modules().items()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def _private(n: str) -> bool:
    return n.startswith("_") and not n.startswith("__")


@pytest.mark.parametrize("where", ["packages", "tests", "benchmarks"])
def test_no_private_names_across_modules(where):
    """No ``from x import _name`` and no ``x._name`` of another of our modules."""
    known = package_modules()
    files = known if where == "packages" else suite_modules(where)
    bad = []
    for name, path in files.items():
        tree = parsed(path)
        bound = {}                                  # local name -> our module
        for target, names, line in imports(name, path, known):
            bad += [f"{path.relative_to(ROOT)}:{line} imports {target}.{n}"
                    for n in names if _private(n) and target != name]
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in known:
                        bound[a.asname or a.name.split(".")[0]] = a.asname and a.name
            elif isinstance(node, ast.ImportFrom):
                mod = _absolute(node, name, path)
                for a in node.names:
                    if f"{mod}.{a.name}" in known:
                        bound[a.asname or a.name] = f"{mod}.{a.name}"
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and _private(node.attr):
                chain, v = [node.attr], node.value
                while isinstance(v, ast.Attribute):
                    chain.append(v.attr)
                    v = v.value
                if isinstance(v, ast.Name) and v.id in bound:
                    target = bound[v.id] or ".".join([v.id] + chain[:0:-1])
                    if target in known and target != name:
                        bad.append(f"{path.relative_to(ROOT)}:{node.lineno} uses "
                                   f"{target}.{node.attr}")
    assert not bad, "private names used across modules:\n" + "\n".join(bad)


def test_no_test_imports_another_test_module():
    tests = suite_modules()
    bad = [f"{p.relative_to(ROOT)}:{line} imports {t}"
           for m, p in tests.items() for t, _, line in imports(m, p, tests)
           if t.split(".")[-1].startswith("test_") and t != m]
    assert not bad, "tests importing test modules (use tests/helpers.py):\n" + "\n".join(bad)


def test_makefile_llvm_path_is_the_python_one():
    """The Makefile installs and exports the libLLVM that ``sim.mitsuba_env`` loads."""
    from sim.mitsuba_env import LLVM_LIBRARY
    lines = [ln for ln in (ROOT / "Makefile").read_text(encoding="utf-8").splitlines()
             if ln.replace(" ", "").startswith("LLVM:=")]
    assert [ln.split(":=", 1)[1].strip() for ln in lines] == [LLVM_LIBRARY]


def test_the_guide_names_files_and_names_that_exist():
    """docs/GUIDE.md walks through the files a change touches: each one it names exists, and
    each ``module.name`` it cites is defined there."""
    import importlib
    import re

    text = (ROOT / "docs" / "GUIDE.md").read_text(encoding="utf-8")
    assert "≤ ~400" in text and str(MAX_LINES) == "400"
    paths = set(re.findall(r"`((?:calib|sim|experiments|tests|scenes|docs|benchmarks)/"
                           r"[\w/.]+\.(?:py|toml|md))`", text))
    assert len(paths) > 15
    missing = sorted(p for p in paths if "<" not in p and not (ROOT / p).exists())
    assert not missing, f"GUIDE.md names files that do not exist: {missing}"
    dotted = set(re.findall(r"`((?:calib|experiments)\.[a-z_0-9]+(?:\.[a-z_0-9]+)?)"
                            r"\.([A-Za-z_][A-Za-z_0-9]*)`", text))
    assert len(dotted) > 8
    for module, name in sorted(dotted):
        try:
            mod = importlib.import_module(module)
        except ImportError:     # ``calib.methods.METHODS`` style: module is one level up
            mod_name, _, attr = module.rpartition(".")
            mod = getattr(importlib.import_module(mod_name), attr)
        assert hasattr(mod, name), f"GUIDE.md cites {module}.{name}, which does not exist"
