"""Cached results of reproduce's deterministic steps (experiments.result_cache): exact round
trips, served only for the same inputs and code, and a second run gives the same result."""

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from experiments import corrected_accuracy as ca
from experiments import protocol, rendered, result_cache, trial, trial_pool


def _round_trip(df):
    return result_cache.frame_from_json(json.loads(json.dumps(result_cache.frame_to_json(df))))


def test_a_table_round_trips_exactly_with_its_dtypes():
    df = pd.DataFrame({"point": np.arange(4), "method": ["a", "b", "c", "d"],
                       "x": [0.1, 1 / 3, np.nan, -np.inf], "ok": [True, False, True, True],
                       "tiny": [5e-324, 1.7976931348623157e308, -0.0, 2.0 ** -1074]})
    back = _round_trip(df)
    pd.testing.assert_frame_equal(df, back, check_exact=True)
    assert np.signbit(back["tiny"].to_numpy()[2])              # -0.0 stays -0.0
    empty = _round_trip(pd.DataFrame([]))
    assert empty.empty and list(empty.columns) == []


def test_served_only_for_the_same_parts_and_code(tmp_path, monkeypatch):
    monkeypatch.setenv("LINESCAN_CACHE", str(tmp_path / "cache"))
    calls = []

    def compute(v):
        def f():
            calls.append(v)
            return pd.DataFrame({"v": [float(v)]})
        return f

    a = result_cache.cached("k", {"seed": 1}, compute(1))
    b = result_cache.cached("k", {"seed": 1}, compute(99))           # served: not computed
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert calls == [1]
    result_cache.cached("k", {"seed": 2}, compute(2))                # other parts
    result_cache.cached("other", {"seed": 1}, compute(3))            # other kind
    monkeypatch.setattr(result_cache, "source_version", lambda: "edited")
    result_cache.cached("k", {"seed": 1}, compute(4))                # other code
    assert calls == [1, 2, 3, 4]


def test_an_entry_that_does_not_decode_is_computed_again(tmp_path, monkeypatch):
    monkeypatch.setenv("LINESCAN_CACHE", str(tmp_path / "cache"))
    result_cache.cached("k", {}, lambda: pd.DataFrame({"v": [1.0]}))

    def bad(obj):
        raise KeyError("columns")

    with pytest.warns(UserWarning, match="does not decode"):
        out = result_cache.cached("k", {}, lambda: pd.DataFrame({"v": [2.0]}), decode=bad)
    assert out["v"].tolist() == [2.0]


def test_the_analytic_reference_is_the_same_when_served(tmp_path, monkeypatch):
    monkeypatch.setenv("LINESCAN_CACHE", str(tmp_path / "cache"))
    cams = protocol.DEFAULT_CAMERAS
    pos = rendered.load_rig().target.positions()
    first = ca.analytic_reference(cams, pos, 0.05, 7, 3)
    with monkeypatch.context() as mp:
        mp.setattr(ca, "_reference", lambda *a: pytest.fail("computed again although cached"))
        again = ca.analytic_reference(cams, pos, 0.05, 7, 3)
    pd.testing.assert_frame_equal(first, again, check_exact=True)
    monkeypatch.setenv("LINESCAN_CACHE", str(tmp_path / "empty"))      # computed afresh
    pd.testing.assert_frame_equal(first, ca.analytic_reference(cams, pos, 0.05, 7, 3),
                                  check_exact=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        other = ca.analytic_reference(cams, pos, 0.06, 7, 3)           # another σ: computed
    assert not other.equals(first)


@pytest.mark.render
@pytest.mark.slow   # renders and detects 2 x 38 small images, calibrates every arm twice
def test_a_second_run_of_a_trial_reads_its_evaluation(tmp_path, monkeypatch):
    monkeypatch.setenv("LINESCAN_CACHE", str(tmp_path / "cache"))
    rig = tmp_path / "rig.toml"
    rig.write_text("[target]\ntranslations = 2\n[sensor]\nrows = 10\n")
    d, (rows, points, models) = trial_pool.evaluated_trial(rig, 2, 5, 1)
    assert models is None and len(rows) == len(protocol.METHODS) * 2
    with monkeypatch.context() as mp:
        mp.setattr(trial, "evaluate", lambda *a, **k: pytest.fail("evaluated again"))
        d2, (rows2, points2, _) = trial_pool.evaluated_trial(rig, 2, 5, 1)
    assert json.dumps(rows2) == json.dumps(rows)                      # every value, bit for bit
    pd.testing.assert_frame_equal(points, points2, check_exact=True)
    fresh, pts_fresh, _ = trial.evaluate(d2, rendered.load_rig(rig).cameras)
    assert json.dumps(fresh) == json.dumps(rows)
    pd.testing.assert_frame_equal(pts_fresh, points, check_exact=True)
