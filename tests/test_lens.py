"""The lens polynomial (calib.lens): derivatives, monotonic and usable intervals, inverse."""

import math

import numpy as np
import pytest

from calib import lens
from calib.errors import DistortionNotInvertibleError, InputError
from calib.model import TABLE1, camera_coords, project

CAM1 = TABLE1[0]
CUBIC = np.array([0.002, 1.05, 0.01, -0.06, 0.0, 0.0])


def test_normalised_is_nan_behind_the_camera():
    x = lens.normalised([1.0, 2.0, 3.0], [2.0, 0.0, -1.0])
    assert x[0] == 0.5 and np.isnan(x[1:]).all()


@pytest.mark.parametrize("order", [1, 2])
def test_derivative_matches_finite_differences(order):
    x, h = np.linspace(-0.7, 0.7, 15), 1e-5
    f = (lambda t: lens.evaluate(CUBIC, t)) if order == 1 else \
        (lambda t: lens.derivative(CUBIC, t))
    fd = (f(x + h) - f(x - h)) / (2 * h)
    np.testing.assert_allclose(lens.derivative(CUBIC, x, order), fd, rtol=1e-8, atol=1e-9)


def test_monotonic_interval_of_a_cubic_is_its_slope_roots():
    # p' = 1.05 + 0.02 x − 0.18 x²: roots by the quadratic formula
    a, b, c = -0.18, 0.02, 1.05
    r = sorted(((-b - math.sqrt(b * b - 4 * a * c)) / (2 * a),
                (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)))
    np.testing.assert_allclose(lens.monotonic_interval(CUBIC), r, rtol=1e-13)
    assert lens.monotonic_interval(lens.IDENTITY) == (-math.inf, math.inf)
    with pytest.raises(DistortionNotInvertibleError, match="c1 = -1"):
        lens.monotonic_interval([0, -1, 0, 0, 0, 0])


def test_usable_interval_ends_at_the_minimum_slope():
    lo, hi = lens.usable_interval(CUBIC)
    m_lo, m_hi = lens.monotonic_interval(CUBIC)
    assert m_lo < lo < 0 < hi < m_hi
    np.testing.assert_allclose(lens.derivative(CUBIC, [lo, hi]), lens.MIN_SLOPE * CUBIC[1],
                               rtol=1e-9)


def test_undistort_inverts_the_projection():
    X, Y = np.meshgrid(np.linspace(-500, 500, 11), np.linspace(-400, 400, 9))
    u = project(CAM1, X.ravel(), Y.ravel(), lens_coeffs=CUBIC)
    X_c, Z_c = camera_coords(CAM1, X.ravel(), Y.ravel())
    on = (u >= -0.5) & (u <= CAM1.width_px - 0.5)
    x = lens.undistort(CAM1, u, CUBIC)
    np.testing.assert_allclose(x[on], (X_c / Z_c)[on], rtol=0, atol=1e-13)
    assert np.isnan(x[~on]).all() and np.isnan(lens.undistort(CAM1, np.nan, CUBIC))


def test_inverse_table_is_the_inverse():
    s = lens.camera_setup(CAM1, CUBIC)
    xd = s.xd_lo + (s.xd_hi - s.xd_lo) * np.arange(lens.TABLE_INTERVALS + 1) / lens.TABLE_INTERVALS
    np.testing.assert_allclose(lens.evaluate(CUBIC, s.table[:, 0]), xd, rtol=0, atol=1e-15)
    assert s.b_lo < s.table[0, 0] and s.table[-1, 0] < s.b_hi and not s.identity


@pytest.mark.parametrize("bad", [[0, 1, 0], [0, 1, np.nan, 0, 0, 0], "abc"])
def test_bad_coefficients(bad):
    with pytest.raises(InputError, match="6 finite numbers"):
        lens.check_coeffs(bad, 1)
