"""The lens polynomial (calib.lens): derivatives, monotonic and usable intervals, inverse."""

import math

import numpy as np
import pytest

from calib import horner, lens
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


def test_invertible_interval_ends_at_the_minimum_slope():
    lo, hi = lens.invertible_interval(CUBIC)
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


LENSES = [CUBIC, lens.eq7_coeffs(CAM1.k), np.array([0.0, 1.0, 0.03, -0.2, 0.05, -0.16]),
          np.array([-0.001, 0.98, 0.0, 0.0, 0.0, 0.0])]


@pytest.mark.parametrize("coeffs", LENSES)
def test_bisection_ends_where_numpys_ends_bit_for_bit(coeffs):
    """The compiled bisection (calib.horner.bisect, under horner.invert_bisect) against the
    vectorised numpy one it replaced, and the scalar Horner of the root brackets
    (horner.horner) against polyval: equal bits, so the inverse's table, and every
    triangulation, are as before."""
    xd = np.linspace(-0.6, 0.6, 257) + np.random.default_rng(1).uniform(-1e-3, 1e-3, 257)
    lo, hi = -0.8, 0.8
    a, b = np.full(xd.shape, lo), np.full(xd.shape, hi)
    for _ in range(horner.BISECT_STEPS):
        mid = 0.5 * (a + b)
        above = lens.evaluate(coeffs, mid) > xd
        b, a = np.where(above, mid, b), np.where(above, a, mid)
    x = 0.5 * (a + b)
    want = x - (lens.evaluate(coeffs, x) - xd) / lens.derivative(coeffs, x)
    got = horner.invert_bisect(coeffs, xd, lo, hi)
    assert got.tobytes() == want.tobytes()
    c = tuple(float(v) for v in coeffs)
    d = np.polynomial.polynomial.polyder(coeffs)
    for t in xd[::16]:
        assert horner.horner(c, float(t)) == float(lens.evaluate(coeffs, t))
        assert horner.horner(horner.derivative_coeffs(coeffs), float(t)) == \
            float(np.polynomial.polynomial.polyval(t, d))


@pytest.mark.parametrize("bad", [[0, 1, 0], [0, 1, np.nan, 0, 0, 0], "abc"])
def test_bad_coefficients(bad):
    with pytest.raises(InputError, match="6 finite numbers"):
        lens.check_coeffs(bad, 1)


# -- the one inversion and its one interval ----------------------------------------------------
FOLDING = CAM1.replace(k1=0.0, k2=-1.2)           # folds inside the sensor on both sides


def _lines_intersection(cams, x1, x2):
    """Eq. 2's two lines X_c − x̃ Z_c = 0 intersected with the kernel's own arithmetic."""
    from calib.model import R_cam_world
    out = []
    for cam, x in zip(cams, (x1, x2)):
        A = R_cam_world(cam)
        out.append((A[0, 0] - x * A[1, 0], A[0, 1] - x * A[1, 1], x * cam.tz_mm - cam.tx_mm))
    (p1, s1, r1), (p2, s2, r2) = out
    inv = 1.0 / (p1 * s2 - s1 * p2)
    return (r1 * s2 - s1 * r2) * inv, (p1 * r2 - r1 * p2) * inv


@pytest.mark.parametrize("coeffs", [None, CUBIC])
def test_triangulate_inverts_each_pixel_exactly_as_undistort(coeffs):
    """triangulate's kernel and lens.undistort run the same inversion: equal bit for bit."""
    from calib.triangulate import triangulate
    cams = TABLE1
    X, Y = np.meshgrid(np.linspace(-500, 500, 41), np.linspace(-400, 400, 33))
    cs = [lens.eq7_coeffs(c.k) if coeffs is None else coeffs for c in cams]
    u1, u2 = (project(c, X.ravel(), Y.ravel(), lens_coeffs=coeffs) for c in cams)
    Xm, Ym = triangulate(*cams, u1, u2, coeffs, coeffs)
    Xr, Yr = _lines_intersection(cams, lens.undistort(cams[0], u1, cs[0]),
                                 lens.undistort(cams[1], u2, cs[1]))
    np.testing.assert_array_equal(Xm, Xr)
    np.testing.assert_array_equal(Ym, Yr)


def test_every_inversion_agrees_on_the_invertible_range():
    """lens.undistort, lens.invert, distortion.undistort, triangulate and check_invertible:
    a pixel is invertible exactly where p(invertible_interval) contains its x̃'."""
    from calib import distortion
    from calib.triangulate import Status, triangulate
    cam, c = FOLDING, lens.eq7_coeffs(FOLDING.k)
    lo, hi = lens.invertible_interval(c)
    img_lo, img_hi = lens.evaluate(c, [lo, hi])
    u = np.linspace(-0.5, cam.width_px - 0.5, 20001)
    xd = (u - cam.u0_px) / cam.alpha_px
    inside = (xd >= img_lo) & (xd <= img_hi)
    assert 0 < inside.sum() < u.size
    for x in (lens.undistort(cam, u, c), lens.invert(c, xd), distortion.undistort(xd, cam.k)):
        np.testing.assert_array_equal(np.isfinite(x), inside)
        np.testing.assert_allclose(lens.evaluate(c, x[inside]), xd[inside], rtol=0, atol=1e-15)
    _, _, st = triangulate(cam, TABLE1[1], u, 1000.0, on_invalid="nan", return_status=True)
    np.testing.assert_array_equal(st == Status.NOT_INVERTIBLE, ~inside)
    u_lo, u_hi = lens.usable_u_range(cam, c)
    np.testing.assert_array_equal((u >= u_lo) & (u <= u_hi), inside)
    with pytest.raises(DistortionNotInvertibleError, match="not invertible"):
        distortion.check_invertible(cam.k, *cam.xd_range())
    # a sensor cut to the invertible range passes
    assert distortion.check_invertible(cam.k, img_lo, img_hi) == (lo, hi)


def test_invert_round_trips_inside_the_interval_and_is_nan_outside():
    lo, hi = lens.invertible_interval(CUBIC)
    x = np.linspace(lo, hi, 1001)
    np.testing.assert_allclose(lens.invert(CUBIC, lens.evaluate(CUBIC, x)), x, rtol=0, atol=1e-12)
    beyond = lens.evaluate(CUBIC, [lo - 1e-3, hi + 1e-3])
    assert np.isnan(lens.invert(CUBIC, beyond)).all() and np.isnan(lens.invert(CUBIC, np.nan))
    assert lens.invert(CUBIC, np.zeros((2, 3))).shape == (2, 3)
