"""Triangulation (Eq. 16): round trips, fused kernel vs plain numpy, invalid pairs, shapes."""

import math
import threading

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from calib import distortion, lens
from calib.errors import DistortionNotInvertibleError, InputError, MeasurementError
from calib.lens import MIN_SLOPE as LENS_MIN_SLOPE
from calib.model import TABLE1, R_cam_world, project, ray_world
from calib.triangulate import PARALLEL_SIN_TOL, Status, triangulate
from tests.helpers import triangulate_reference

CAM1, CAM2 = TABLE1
TOL_MM = 1e-9


def field_grid(nx=101, ny=81):
    X, Y = np.meshgrid(np.linspace(-500, 500, nx), np.linspace(-400, 400, ny))
    return X.ravel(), Y.ravel()


def ray_params(cams, u1, u2):
    """Independent check: t1, t2 with c1 + t1 d1 = c2 + t2 d2 (calib.model.ray_world)."""
    (o1, d1), (o2, d2) = ray_world(cams[0], u1), ray_world(cams[1], u2)
    t = np.empty((d1.shape[0], 2))
    for i in range(d1.shape[0]):
        t[i] = np.linalg.solve(np.stack([d1[i], -d2[i]], axis=1), o2 - o1)
    return t


# -- lens polynomial ----------------------------------------------------------------

def test_eq7_coeffs_is_eq7():
    x = np.linspace(-0.8, 0.8, 33)
    for cam in TABLE1:
        np.testing.assert_allclose(lens.evaluate(lens.eq7_coeffs(cam.k), x),
                                   distortion.distort(x, cam.k), rtol=0, atol=1e-15)
        np.testing.assert_allclose(lens.derivative(lens.eq7_coeffs(cam.k), x),
                                   distortion.d_distort_dx(x, cam.k), rtol=0, atol=1e-14)


@pytest.mark.parametrize("k", [(1.05e-5, -0.0443, -0.16), (3.4e-3, -0.021, -0.14),
                               (0.0, 0.3, 0.0), (0.02, 0.1, 0.05), (0.0, 0.0, 0.0)])
def test_monotonic_interval_bounds_where_the_slope_vanishes(k):
    """Eq. 7's slope is 0 at each finite bound and positive everywhere inside."""
    lo, hi = lens.monotonic_interval(lens.eq7_coeffs(k))
    assert lo < 0 < hi
    for end in (lo, hi):
        if np.isfinite(end):
            assert abs(distortion.d_distort_dx(end, k)) < 1e-9
    inside = np.linspace(max(lo, -10.0), min(hi, 10.0), 2001)[1:-1]
    assert np.all(distortion.d_distort_dx(inside, k) > 0)


# -- round trips ----------------------------------------------------------------

@pytest.mark.parametrize("impl", [triangulate, triangulate_reference])
def test_round_trip_table1_field(impl):
    X, Y = field_grid()
    u1, u2 = project(CAM1, X, Y), project(CAM2, X, Y)
    Xm, Ym = impl(CAM1, CAM2, u1, u2)
    assert np.abs(Xm - X).max() < TOL_MM and np.abs(Ym - Y).max() < TOL_MM


@st.composite
def rigs(draw):
    # rounded: calib.distortion (not under test here) fails on ~1e-300 coefficients
    f = lambda lo, hi: round(draw(st.floats(lo, hi, allow_nan=False)), 6)  # noqa: E731
    cams = []
    for base in TABLE1:
        k = (f(-0.01, 0.01), f(-0.1, 0.05), f(-0.2, 0.05))
        cams.append(base.replace(alpha_px=base.alpha_px * f(0.7, 1.3), u0_px=f(850, 1200),
                                 theta_deg=base.theta_deg + f(-8, 8),
                                 tx_mm=base.tx_mm + f(-150, 150), tz_mm=base.tz_mm * f(0.8, 1.3),
                                 k0=k[0], k1=k[1], k2=k[2]))
    return tuple(cams)


def visible_points(cams, u_of):
    X, Y = field_grid(41, 33)
    u = [u_of(cam, X, Y) for cam in cams]
    ok = np.ones(X.size, bool)
    for cam, uk in zip(cams, u):
        ok &= np.isfinite(uk) & (uk >= -0.5) & (uk <= cam.width_px - 0.5)
    # keep well-conditioned points: near the baseline (rays at a grazing angle) the error
    # is rounding / sin(angle), legitimately above 1e-9 mm
    for k in (0, 1):
        u[k] = np.where(ok, u[k], cams[k].u0_px)
    d1, d2 = ray_world(cams[0], u[0])[1], ray_world(cams[1], u[1])[1]
    ok &= np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) > 0.05
    assume(ok.sum() >= 20)
    return X[ok], Y[ok], u[0][ok], u[1][ok]


@given(rigs())
def test_round_trip_random_rigs(cams):
    for cam in cams:
        try:
            distortion.check_invertible(cam.k, *cam.xd_range())
        except DistortionNotInvertibleError:
            assume(False)
    X, Y, u1, u2 = visible_points(cams, project)
    Xm, Ym = triangulate(*cams, u1, u2)
    assert np.abs(Xm - X).max() < TOL_MM and np.abs(Ym - Y).max() < TOL_MM
    Xr, Yr = triangulate_reference(*cams, u1, u2)
    assert np.abs(Xr - Xm).max() < TOL_MM and np.abs(Yr - Ym).max() < TOL_MM


@given(rigs(), st.floats(-0.01, 0.01), st.floats(0.9, 1.1), st.floats(-0.05, 0.05),
       st.floats(-0.1, 0.05, allow_subnormal=False))
def test_round_trip_general_lens(cams, c0, c1, c2, c3):
    """A Ma-style cubic with c0 != 0, c1 != 1: fused vs bisection reference vs truth."""
    coeffs = np.array([c0, c1, c2, c3, 0.0, 0.0])
    for cam in cams:     # lenses usable over the whole sensor (folds: test_folding_lens_*)
        assume(lens.usable_u_range(cam, coeffs) == (-0.5, cam.width_px - 0.5))
    X, Y, u1, u2 = visible_points(cams, lambda cam, X, Y: project(cam, X, Y, lens_coeffs=coeffs))
    Xm, Ym = triangulate(*cams, u1, u2, coeffs, coeffs)
    assert np.abs(Xm - X).max() < TOL_MM and np.abs(Ym - Y).max() < TOL_MM
    Xr, Yr = triangulate_reference(*cams, u1, u2, coeffs, coeffs)
    assert np.abs(Xr - Xm).max() < TOL_MM and np.abs(Yr - Ym).max() < TOL_MM


@pytest.mark.parametrize("tiny", [1e-31, -1e-31, 2.2e-311, -7e-283])
def test_negligible_coefficients(tiny):
    """Coefficients far too small to matter change nothing (no overflow in the root finder)."""
    X, Y = field_grid(21, 17)
    u1, u2 = project(CAM1, X, Y), project(CAM2, X, Y)
    c1 = lens.eq7_coeffs(CAM1.k)
    c1[4] = tiny
    Xm, Ym = triangulate(CAM1, CAM2, u1, u2, lens_coeffs1=c1)
    assert np.abs(Xm - X).max() < TOL_MM and np.abs(Ym - Y).max() < TOL_MM


def test_fused_equals_reference_on_arbitrary_pairs(rng):
    """Any pixel pairs (most do not come from one point): same status, same point (Eq. 16)."""
    n = 5000
    u1 = rng.uniform(-0.5, CAM1.width_px - 0.5, n)
    u2 = rng.uniform(-0.5, CAM2.width_px - 0.5, n)
    u1[:50] = np.nan
    u2[50:100] = rng.uniform(2048, 3000, 50)
    X, Y, s = triangulate(CAM1, CAM2, u1, u2, on_invalid="nan", return_status=True)
    Xr, Yr, sr = triangulate_reference(CAM1, CAM2, u1, u2, on_invalid="nan", return_status=True)
    np.testing.assert_array_equal(s, sr)
    ok = s == Status.OK
    assert ok.sum() > 1000 and (s == Status.BEHIND).sum() > 100
    assert np.all(np.isnan(X[~ok])) and np.all(np.isnan(Y[~ok]))
    scale = 1.0 + np.hypot(X[ok], Y[ok])
    assert np.max(np.abs(X[ok] - Xr[ok]) / scale) < 1e-12
    assert np.max(np.abs(Y[ok] - Yr[ok]) / scale) < 1e-12


@pytest.mark.slow   # ~3.5 s: numba threads
def test_parallel_kernel_matches_serial_and_threads(rng):
    n = 30_000                                   # above the parallel threshold
    X_w, Y_w = rng.uniform(-500, 500, n), rng.uniform(-400, 400, n)
    u1, u2 = project(CAM1, X_w, Y_w), project(CAM2, X_w, Y_w)
    X, Y = triangulate(CAM1, CAM2, u1, u2)
    chunks = [triangulate(CAM1, CAM2, u1[i:i + 1000], u2[i:i + 1000]) for i in range(0, n, 1000)]
    np.testing.assert_array_equal(X, np.concatenate([c[0] for c in chunks]))
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", triangulate(CAM1, CAM2, u1, u2)))
    th.start()
    th.join()
    np.testing.assert_array_equal(out["r"][1], Y)


# -- invalid pairs ----------------------------------------------------------------

def test_nonfinite_pairs():
    u1 = np.array([1000.0, np.nan, 1000.0, np.inf, 1000.0])
    u2 = np.array([1000.0, 1000.0, -np.inf, 1000.0, 1000.0])
    with pytest.raises(MeasurementError, match=r"pair 1: .*not finite .*\(3 of 5 pairs invalid"):
        triangulate(CAM1, CAM2, u1, u2)
    X, Y, s = triangulate(CAM1, CAM2, u1, u2, on_invalid="nan", return_status=True)
    np.testing.assert_array_equal(s, [0, 1, 1, 1, 0])
    assert np.isnan(X[1:4]).all() and np.isfinite(X[[0, 4]]).all() and np.isnan(Y[1:4]).all()


def test_off_sensor_pairs():
    w = CAM1.width_px
    u1 = np.array([-0.5, -0.5000001, 1000.0, w - 0.5, 1000.0])
    u2 = np.array([w - 0.5, 1000.0, w - 0.5 + 1e-9, 1000.0, -0.5])
    s = triangulate(CAM1, CAM2, u1, u2, on_invalid="nan", return_status=True)[2]
    assert s[1] == s[2] == Status.OFF_SENSOR
    assert Status.OFF_SENSOR not in s[[0, 3, 4]]          # the sensor edges themselves are on it
    with pytest.raises(MeasurementError, match=r"pair 0: u1 = -0.5000001 px is off camera 1"):
        triangulate(CAM1, CAM2, u1[1:], u2[1:])
    with pytest.raises(MeasurementError, match=r"pair 0: u2 = 2047.500000001 px is off camera 2"):
        triangulate(CAM1, CAM2, u1[2:3], u2[2:3])


def parallel_pixel(eps_rad):
    """u1, u2 whose lines make the angle eps_rad (0 = parallel), both on the sensors.

    The cameras face each other, so the two rays point opposite ways (angle π − eps).
    """
    u1 = 0.0
    _, d1 = ray_world(CAM1, u1)
    c, s = math.cos(eps_rad), math.sin(eps_rad)
    d = -np.array([[c, -s], [s, c]]) @ d1[0]
    xc = R_cam_world(CAM2) @ d                               # direction in camera 2's frame
    assert xc[1] > 0
    u2 = float(CAM2.alpha_px * distortion.distort(xc[0] / xc[1], CAM2.k) + CAM2.u0_px)
    assert 0 <= u2 < CAM2.width_px
    return u1, u2


def test_parallel_rays():
    for eps, parallel in [(0.0, True), (0.5 * PARALLEL_SIN_TOL, True),
                          (-0.5 * PARALLEL_SIN_TOL, True), (2 * PARALLEL_SIN_TOL, False),
                          (-2 * PARALLEL_SIN_TOL, False)]:
        u1, u2 = parallel_pixel(eps)
        s = triangulate(CAM1, CAM2, u1, u2, on_invalid="nan", return_status=True)[2]
        sr = triangulate_reference(CAM1, CAM2, u1, u2, on_invalid="nan", return_status=True)[2]
        assert (s == Status.PARALLEL) == parallel and s == sr, (eps, s)
    with pytest.raises(MeasurementError, match="parallel"):
        triangulate(CAM1, CAM2, *parallel_pixel(0.0))


def test_behind_camera_matches_ray_intersection():
    u = np.linspace(-0.5, 2047.5, 40)
    u1, u2 = (a.ravel() for a in np.meshgrid(u, u))
    s = triangulate(CAM1, CAM2, u1, u2, on_invalid="nan", return_status=True)[2]
    t = ray_params(TABLE1, u1, u2)
    behind = (t <= 0).any(axis=1)
    assert behind.sum() > 100 and (~behind).sum() > 100
    np.testing.assert_array_equal(s == Status.BEHIND, behind)
    with pytest.raises(MeasurementError, match="behind a camera"):
        triangulate(CAM1, CAM2, u1[behind][:3], u2[behind][:3])


def test_folding_lens_marks_pixels_beyond_the_fold(rng):
    """A lens that folds inside the sensor measures up to the fold, and flags pixels past it."""
    bad = CAM1.replace(k1=0.0, k2=-1.2)
    with pytest.raises(DistortionNotInvertibleError):
        distortion.check_invertible(bad.k, *bad.xd_range())     # the whole sensor: not invertible
    x_lo, x_hi = lens.monotonic_interval(lens.eq7_coeffs(bad.k))
    u_lo, u_hi = lens.usable_u_range(bad, lens.eq7_coeffs(bad.k))
    # the usable range ends just inside the fold (slope LENS_MIN_SLOPE · c1 there)
    fold_lo = bad.alpha_px * distortion.distort(x_lo, bad.k) + bad.u0_px
    fold_hi = bad.alpha_px * distortion.distort(x_hi, bad.k) + bad.u0_px
    assert -0.5 < u_lo and u_hi < bad.width_px - 0.5
    assert 0 < u_lo - fold_lo < 5 and 0 < fold_hi - u_hi < 5
    x_ends = distortion.undistort((np.array([u_lo, u_hi]) - bad.u0_px) / bad.alpha_px, bad.k,
                                  bounds=(x_lo, x_hi))
    slope = distortion.d_distort_dx(x_ends, bad.k)
    np.testing.assert_allclose(slope, LENS_MIN_SLOPE, rtol=1e-6)
    # points whose image is inside the usable range triangulate exactly, the rest are flagged
    X, Y = field_grid(41, 33)
    u1, u2 = project(bad, X, Y), project(CAM2, X, Y)
    inside = (u1 > u_lo) & (u1 < u_hi)
    assert inside.any()
    Xm, Ym, status = triangulate(bad, CAM2, u1[inside], u2[inside], return_status=True)
    assert np.all(status == Status.OK) and np.abs(Xm - X[inside]).max() < 1e-6
    u_out = np.array([u_lo - 1.0, u_hi + 1.0])
    for impl in (triangulate, triangulate_reference):
        _, _, st_out = impl(bad, CAM2, u_out, [1000.0, 1000.0], on_invalid="nan",
                            return_status=True)
        assert list(st_out) == [Status.NOT_INVERTIBLE] * 2
    with pytest.raises(MeasurementError, match="beyond its lens's usable range"):
        triangulate(bad, CAM2, u_out, [1000.0, 1000.0])
    with pytest.raises(DistortionNotInvertibleError, match="c1 = -1"):
        triangulate(CAM1, CAM2, 1000.0, 1000.0, lens_coeffs1=[0, -1, 0, 0, 0, 0])


@pytest.mark.parametrize("kwargs, match", [
    (dict(lens_coeffs1=[0, 1, 0]), "6 finite numbers"),
    (dict(lens_coeffs2=[0, 1, np.nan, 0, 0, 0]), "6 finite numbers"),
    (dict(on_invalid="ignore"), "on_invalid"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(InputError, match=match):
        triangulate(CAM1, CAM2, 1000.0, 1000.0, **kwargs)


def test_bad_pixels_and_cameras():
    with pytest.raises(InputError, match="numeric"):
        triangulate(CAM1, CAM2, ["a"], [1.0])
    with pytest.raises(InputError, match="incompatible shapes"):
        triangulate(CAM1, CAM2, np.ones(3), np.ones(4))
    with pytest.raises(InputError, match="CameraParams"):
        triangulate("cam", CAM2, 1.0, 1.0)


# -- shapes ----------------------------------------------------------------

def test_shapes():
    X0, Y0 = 120.0, -35.0
    u1, u2 = float(project(CAM1, X0, Y0)), float(project(CAM2, X0, Y0))
    X, Y = triangulate(CAM1, CAM2, u1, u2)
    assert X.shape == () and Y.shape == () and abs(X - X0) < TOL_MM and abs(Y - Y0) < TOL_MM
    X, Y, s = triangulate(CAM1, CAM2, np.full((2, 3), u1), u2, return_status=True)
    assert X.shape == Y.shape == s.shape == (2, 3) and s.dtype == np.int8 and not s.any()
    X, Y = triangulate(CAM1, CAM2, np.empty(0), np.empty(0))
    assert X.shape == Y.shape == (0,)
    X, Y = triangulate_reference(CAM1, CAM2, np.empty(0), np.empty(0))
    assert X.shape == Y.shape == (0,)
    bad = np.full((2, 2), u1)
    bad[1, 0] = np.nan
    with pytest.raises(MeasurementError, match=r"pair \(1, 0\)"):
        triangulate(CAM1, CAM2, bad, u2)


def test_sensor_on_one_side_of_the_principal_point():
    """width 1024 < u0: the whole sensor maps to x' < 0 (bracket away from the axis)."""
    cams = (CAM1.replace(width_px=1024), CAM2)
    s = triangulate(*cams, 1500.0, 1000.0, on_invalid="nan", return_status=True)[2]
    assert s == Status.OFF_SENSOR
    X, Y = field_grid()
    u1, u2 = project(cams[0], X, Y), project(cams[1], X, Y)
    on = (u1 <= 1023.5) & (u1 >= -0.5)
    Xm, Ym = triangulate(*cams, u1[on], u2[on])
    assert np.abs(Xm - X[on]).max() < TOL_MM and np.abs(Ym - Y[on]).max() < TOL_MM


def test_kernel_layout_names_the_packed_fields():
    """camera_pack fills the 24 floats where the G_* names of calib.triangulate say."""
    from calib import triangulate as tri
    g, table = tri.camera_pack(CAM1, None)
    A = R_cam_world(CAM1)
    assert len(g) == tri.G_SIZE
    assert (g[tri.G_ALPHA], g[tri.G_U0], g[tri.G_TX], g[tri.G_TZ]) == \
        (CAM1.alpha_px, CAM1.u0_px, CAM1.tx_mm, CAM1.tz_mm)
    assert g[tri.G_C:tri.G_C + 6] == tuple(lens.eq7_coeffs(CAM1.k))
    assert g[tri.G_A:tri.G_A + 4] == tuple(A.ravel())
    assert (g[tri.G_U_LO], g[tri.G_U_HI]) == (-0.5, CAM1.width_px - 0.5)
    assert g[tri.G_M] == table.shape[0] - 1 == lens.TABLE_INTERVALS and g[tri.G_IDENTITY] == 0
    assert g[tri.G_B_LO] < table[0, 0] and table[-1, 0] < g[tri.G_B_HI]
