"""Regression suite on committed rendered data: detect, calibrate, measure, compare.

The data and the recorded values come from ``python -m tests.regression.regenerate``;
each tolerance is ``tol_sigmas`` (4) times the standard deviation of that value over
re-renders with other seeds, recorded in ``data/metadata.json`` — not picked to pass.
"""

import json

import pytest

from tests.regression.dataset import DATA, METRICS, score

META = DATA / "metadata.json"


@pytest.fixture(scope="module")
def meta():
    # the data set is committed: its absence is a failure, not a skip
    assert META.is_file(), f"{META} missing: run python -m tests.regression.regenerate"
    return json.loads(META.read_text())


@pytest.fixture(scope="module")
def scored():
    return score(DATA)


def test_data_set_is_small():
    size = sum(f.stat().st_size for f in DATA.rglob("*") if f.is_file())
    assert size < 5e6


@pytest.mark.parametrize("method", ["wang2022", "ma2014"])
@pytest.mark.parametrize("metric", METRICS)
def test_results_hold_recorded_values(scored, meta, method, metric):
    rec = meta["recorded"][method][metric]
    assert rec["sd_over_seeds"] > 0          # a tolerance of 0 would mean the spread was lost
    assert scored[method][metric] == pytest.approx(rec["value"], abs=rec["tolerance"])


def test_detection_holds_recorded_value(scored, meta):
    rec = meta["recorded"]["detection"]["rms_px"]
    assert scored["detection"]["rms_px"] == pytest.approx(rec["value"], abs=rec["tolerance"])
    assert scored["detection"]["n_obs"] == meta["n_obs_wang2022"]


def test_tolerances_are_four_sigma(meta):
    for group in ("wang2022", "ma2014", "detection"):
        for rec in meta["recorded"][group].values():
            assert rec["tolerance"] == pytest.approx(meta["tol_sigmas"] * rec["sd_over_seeds"])
            assert len(rec["all_seeds"]) == len(meta["seeds"]) >= 5
