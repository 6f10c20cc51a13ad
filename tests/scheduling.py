"""How ``make test`` spreads the suite over its two processes (pytest-xdist ``--dist
loadgroup``): the longest work first, and a module's shared fixtures built once.

A *unit* of work goes to one process whole. Each test is a unit of its own, except the
tests that use a module-, class- or package-scoped fixture: those of one module form one
unit (marker ``xdist_group``), so that fixture is built once, as under ``--dist
loadfile``. The units are then put in order of their measured CPU cost, the largest first
(``tests/costs.json``; a test not listed there counts :data:`DEFAULT_COST_S`), and xdist
hands the next unit to whichever process runs dry (``--no-loadscope-reorder`` keeps this
order). Largest-first keeps the two processes finishing together: under ``loadfile`` in
collection order, one process ran the last rendering files alone for ~12 minutes.

The order only changes which process runs a test and when, never what it checks; a run
in one process (``-n 0``, ``-p no:xdist``) keeps pytest's own order. ``tests/costs.json``
is refreshed by ``make test-costs`` (``$LINESCAN_TEST_COSTS_OUT``: each process writes the
CPU seconds of every test it ran, set-up and tear-down included).
"""

from __future__ import annotations

import json
import os
import resource
import time
from pathlib import Path

import pytest

#: Measured CPU seconds per test node id (set-up, call and tear-down, the process's own
#: CPU and that of its finished subprocesses), rounded; tests under 0.2 s are left out.
COSTS_FILE = Path(__file__).with_name("costs.json")
#: The cost of a test missing from the table (s): about the median test's. Our choice:
#: a new test runs among the short ones until the table is refreshed.
DEFAULT_COST_S = 0.05
#: Fixture scopes that a unit must keep together.
SHARED_SCOPES = ("module", "class", "package")


def load_costs(path: Path = COSTS_FILE) -> dict[str, float]:
    """``{node id: CPU s}`` from ``path``; empty when the file is absent."""
    return json.loads(path.read_text()) if path.is_file() else {}


def shared_fixture_module(item: pytest.Item) -> str | None:
    """The test's module path if it uses a fixture of a scope in :data:`SHARED_SCOPES`
    (its own module's or a conftest's), else ``None``."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return None
    for defs in info.name2fixturedefs.values():
        if defs and defs[-1].scope in SHARED_SCOPES:
            return item.nodeid.split("::")[0]
    return None


def order_units(items: list[pytest.Item], costs: dict[str, float]) -> list[pytest.Item]:
    """``items`` grouped into units and sorted by unit cost, largest first; ties and the
    tests inside a unit keep their collection order (the same order in every process,
    as xdist requires). Adds the ``xdist_group`` marker to grouped tests."""
    units: dict[str, list[pytest.Item]] = {}
    for item in items:
        group = shared_fixture_module(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
        units.setdefault(group or item.nodeid, []).append(item)
    order = sorted(units.values(),
                   key=lambda u: -sum(costs.get(i.nodeid, DEFAULT_COST_S) for i in u))
    return [item for unit in order for item in unit]


class SchedulingPlugin:
    """Orders the collection (xdist only) and, when ``$LINESCAN_TEST_COSTS_OUT`` is set,
    records each test's CPU seconds to ``<that path>.<worker>.json``."""

    def __init__(self) -> None:
        self.out = os.environ.get("LINESCAN_TEST_COSTS_OUT")
        self.spent: dict[str, float] = {}

    @pytest.hookimpl(trylast=True)
    def pytest_collection_modifyitems(self, session, config, items):
        if os.environ.get("PYTEST_XDIST_WORKER") is not None and config.getvalue("loadgroup"):
            items[:] = order_units(items, load_costs())

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(self, item, nextitem):
        if not self.out:
            yield
            return
        t0 = cpu_s()
        yield
        self.spent[item.nodeid] = cpu_s() - t0

    def pytest_sessionfinish(self, session):
        if self.out and self.spent:
            worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
            Path(f"{self.out}.{worker}.json").write_text(json.dumps(self.spent, indent=0))


def cpu_s() -> float:
    """CPU seconds of this process (all threads) and its finished subprocesses."""
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + child.ru_utime + child.ru_stime


def merge_costs(paths: list[Path], out: Path = COSTS_FILE, floor_s: float = 0.2) -> int:
    """Write the recorded costs of ``paths`` to ``out`` (rounded to 0.1 s, tests under
    ``floor_s`` left out, sorted by node id); returns how many were kept."""
    spent: dict[str, float] = {}
    for p in paths:
        spent.update(json.loads(p.read_text()))
    kept = {k: round(v, 1) for k, v in sorted(spent.items()) if v >= floor_s}
    out.write_text(json.dumps(kept, indent=1) + "\n")
    return len(kept)


if __name__ == "__main__":        # make test-costs: merge what the processes recorded
    import sys

    prefix = Path(sys.argv[1])
    print(f"{merge_costs(sorted(prefix.parent.glob(prefix.name + '.*.json')))} tests kept "
          f"in {COSTS_FILE}")
