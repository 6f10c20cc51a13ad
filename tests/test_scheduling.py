"""tests/scheduling.py: the order the two test processes take the suite in."""

from __future__ import annotations

import json
from types import SimpleNamespace

from tests.scheduling import DEFAULT_COST_S, merge_costs, order_units


class FakeItem:
    """What order_units reads of a pytest item: its node id, its fixtures' scopes, and
    the markers it is given."""

    def __init__(self, nodeid, scopes=()):
        self.nodeid = nodeid
        self._fixtureinfo = SimpleNamespace(name2fixturedefs={
            f"f{i}": [SimpleNamespace(scope=s)] for i, s in enumerate(scopes)})
        self.marks = []

    def add_marker(self, mark):
        self.marks.append(mark)


def test_largest_unit_first_and_a_shared_fixture_keeps_its_tests_together():
    items = [FakeItem("a.py::t1"), FakeItem("b.py::t1", ["module"]), FakeItem("a.py::t2"),
             FakeItem("b.py::t2", ["function", "module"]), FakeItem("c.py::t1", ["session"])]
    costs = {"a.py::t1": 1.0, "a.py::t2": 5.0, "b.py::t1": 2.0, "b.py::t2": 2.5}
    order = [i.nodeid for i in order_units(items, costs)]
    # units: a.py::t2 (5), b.py (4.5, collection order kept inside), a.py::t1 (1), c.py (default)
    assert order == ["a.py::t2", "b.py::t1", "b.py::t2", "a.py::t1", "c.py::t1"]
    assert [m.args for m in items[1].marks] == [("b.py",)] == [m.args for m in items[3].marks]
    assert items[0].marks == [] and items[4].marks == []      # session scope: per process anyway
    # the same input gives the same order (every xdist process must collect the same)
    assert [i.nodeid for i in order_units(items, costs)] == order


def test_unlisted_tests_keep_collection_order_at_the_default_cost():
    items = [FakeItem(f"x.py::t{k}") for k in range(4)]
    order = order_units(items, {"x.py::t3": DEFAULT_COST_S * 2})
    assert [i.nodeid for i in order] == ["x.py::t3", "x.py::t0", "x.py::t1", "x.py::t2"]


def test_merged_costs_are_rounded_and_the_short_ones_left_out(tmp_path):
    (tmp_path / "run.gw0.json").write_text(json.dumps({"a::t": 1.234, "a::u": 0.01}))
    (tmp_path / "run.gw1.json").write_text(json.dumps({"b::t": 0.25}))
    out = tmp_path / "costs.json"
    assert merge_costs(sorted(tmp_path.glob("run.*.json")), out) == 2
    assert json.loads(out.read_text()) == {"a::t": 1.2, "b::t": 0.2}
