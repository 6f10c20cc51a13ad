"""Regression suite on committed rendered data: detect, calibrate, measure, compare.

Two kinds of test (``tests/regression/dataset.py`` describes the data):

* **exact**: :func:`score` on the committed images is deterministic, so every detected
  u, the detection and reprojection RMS and σ̂ must equal ``expected.json`` to ``REL``
  (1e-9 relative). What the fit then puts along Eq. 14's weak direction is not fixed by
  the data to that precision: the same u on two x86-64 CPUs (different BLAS kernels) gave
  wang2022 parameters 3.7e-4 px apart in u0 (2e-7 of its standard error of 1808 px on
  these 16-row images) and measured points 6e-9 mm apart (2e-8 of their predicted σ), with
  identical residuals. So the fit's outputs (parameter errors, mm scores) are compared to
  ``FIT_SD`` (1e-5) of their own standard error (``score``'s ``sd``): 50x the measured
  difference, and still ~1e-3 of what moving the detector window by 1 px does. A change
  meant to move them regenerates it (``make regen-regression``) and says why.
* **statistical**: the same scores must be a plausible draw from the spread over render
  seeds recorded in ``metadata.json`` (``python -m tests.regression.regenerate --render``):
  a Student-t prediction interval from the other seeds, Bonferroni-corrected over
  all scores tested.
"""

import json
import math

import numpy as np
import pytest

from tests.regression.dataset import DATA, EXPECTED, METRICS, score

META = DATA / "metadata.json"
#: Relative tolerance of the exact comparison (float64 round-off across BLAS builds).
REL = 1e-9
#: Tolerance of the fit's outputs, in units of their own standard error (module docstring).
FIT_SD = 1e-5
#: Which standard error (``score``'s ``sd``) scales each fit output.
SD_OF = {"rms_x_mm": "x_mm", "max_abs_dx_mm": "x_mm", "rms_y_mm": "y_mm",
         "max_abs_dy_mm": "y_mm", "err_cam1_alpha_px": "cam1_alpha_px",
         "err_cam1_u0_px": "cam1_u0_px", "err_cam2_alpha_px": "cam2_alpha_px",
         "err_cam2_u0_px": "cam2_u0_px"}
#: Family-wise false-alarm rate of the statistical test.
ALPHA = 0.01
U_KEYS = ("wang2022", "ma2014", "test_cam1", "test_cam2")


def _load(path):
    # the data set is committed: its absence is a failure, not a skip
    assert path.is_file(), f"{path} missing: run make regen-regression"
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def meta():
    return _load(META)


@pytest.fixture(scope="module")
def expected():
    return _load(EXPECTED)["score"]


@pytest.fixture(scope="module")
def scored():
    return score(DATA)


def test_data_set_is_small():
    size = sum(f.stat().st_size for f in DATA.rglob("*") if f.is_file())
    assert size < 5e6


def _same(a, b):
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=REL, abs_tol=1e-12)


@pytest.mark.parametrize("key", U_KEYS)
def test_detected_u_exact(scored, expected, key):
    got, want = scored["u_px"][key], expected["u_px"][key]
    assert len(got) == len(want)
    bad = [i for i, (a, b) in enumerate(zip(got, want)) if not _same(a, b)]
    assert not bad, f"{len(bad)} u differ, first at {bad[0]}: {got[bad[0]]} vs {want[bad[0]]}"


@pytest.mark.parametrize("method", ["wang2022", "ma2014"])
@pytest.mark.parametrize("metric", METRICS + ("sigma_px",))
def test_scores_exact(scored, expected, method, metric):
    got, want = np.atleast_1d(scored[method][metric]), np.atleast_1d(expected[method][metric])
    if metric in SD_OF:
        sd = expected[method]["sd"][SD_OF[metric]]
        assert np.all(np.abs(got - want) <= FIT_SD * sd), (got, want, FIT_SD * sd)
    else:
        assert all(_same(float(a), float(b)) for a, b in zip(got, want)), (got, want)


def test_detection_exact(scored, expected):
    assert scored["detection"]["n_obs"] == expected["detection"]["n_obs"]
    assert _same(scored["detection"]["rms_px"], expected["detection"]["rms_px"])


def _cases():
    return ([("detection", "rms_px")]
            + [(m, k) for m in ("wang2022", "ma2014") for k in METRICS])


@pytest.mark.parametrize("group,metric", _cases())
def test_scores_within_spread_over_seeds(scored, meta, group, metric):
    from scipy import stats

    rec = meta["recorded"][group][metric]
    others = np.array(rec["all_seeds"][1:], float)      # seed 0 is the committed one
    n = others.size
    assert n >= 4, "too few seeds recorded for a spread"
    sd = float(np.std(others, ddof=1))
    assert sd > 0
    q = stats.t.ppf(1.0 - ALPHA / (2 * len(_cases())), n - 1) * math.sqrt(1.0 + 1.0 / n)
    value = scored[group][metric]
    assert abs(value - others.mean()) <= q * sd, (
        f"{group}.{metric} = {value:.6g}, seeds {others.mean():.6g} ± {sd:.3g} (limit {q:.2f} sd)")
