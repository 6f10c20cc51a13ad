"""The one projection (calib.projection): its Jacobians against central differences over
random cameras and points, and the optimiser's kernels pinned to it bit for bit."""

import math

import numpy as np
import pytest

from calib.baselines.ma2014 import jacobians as ma2014_jacobians
from calib.model import CameraParams, jacobian_params, jacobian_world
from calib.projection import N_EQ7, N_POLY, project
from calib.refine import residual_jacobian

N_CAMERAS = 12


def random_camera(rng, camera_id):
    """A camera that sees the default field, with a realistic Eq. 7 lens."""
    th = rng.uniform(20.0, 35.0) * (1 if camera_id == 1 else -1)
    return CameraParams(id=camera_id, alpha_px=rng.uniform(1000, 2000),
                        u0_px=rng.uniform(900, 1150), theta_deg=th,
                        tx_mm=rng.uniform(-100, 100), tz_mm=rng.uniform(1200, 1600),
                        k0=rng.uniform(-0.01, 0.01), k1=rng.uniform(-0.05, 0.05),
                        k2=rng.uniform(-0.2, 0.2))


def random_lens(rng):
    return np.array([rng.uniform(-1e-3, 1e-3), rng.uniform(0.95, 1.05), rng.uniform(-0.02, 0.02),
                     rng.uniform(-0.05, 0.05), rng.uniform(-0.02, 0.02), rng.uniform(-0.1, 0.1)])


def cases():
    rng = np.random.default_rng(20260518)
    out = []
    for i in range(N_CAMERAS):
        cam = random_camera(rng, 1 + i % 2)
        out.append((cam, random_lens(rng), rng.uniform(-500, 500, 50), rng.uniform(-400, 400, 50)))
    return out


CASES = cases()
# central-difference steps per parameter (alpha, u0, θ rad, tx, tz, lens terms) and for X, Y mm;
# truncation h² |u'''| and rounding eps |u| / h both stay below ~1e-6 px
STEP = np.array([1e-3, 1e-3, 1e-7, 1e-4, 1e-3] + [1e-6] * 6)
STEP_W_MM = 1e-4


def _central(f, p0, h):
    cols = []
    for i in range(p0.size):
        e = np.zeros_like(p0)
        e[i] = h[i]
        cols.append((f(p0 + e) - f(p0 - e)) / (2 * h[i]))
    return np.stack(cols, axis=-1)


def _assert_jacobian(J, J_fd):
    scale = np.abs(J).max(axis=0)
    np.testing.assert_allclose(J / scale, J_fd / scale, rtol=0, atol=1e-6)


@pytest.mark.parametrize("cam,cf,X,Y", CASES)
def test_eq7_jacobians_match_central_differences(cam, cf, X, Y):
    u, J, Jw = project(cam, X, Y, get_gradients=True)
    assert J.shape == (X.size, N_EQ7) and Jw.shape == (X.size, 2)
    np.testing.assert_array_equal(u, project(cam, X, Y))
    J_fd = _central(lambda p: project(CameraParams.from_vector(cam.id, p), X, Y),
                    cam.to_vector(), STEP[:N_EQ7])
    _assert_jacobian(J, J_fd)
    h = STEP_W_MM
    Jw_fd = np.stack([(project(cam, X + h, Y) - project(cam, X - h, Y)) / (2 * h),
                      (project(cam, X, Y + h) - project(cam, X, Y - h)) / (2 * h)], axis=1)
    np.testing.assert_allclose(Jw, Jw_fd, rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("cam,cf,X,Y", CASES)
def test_lens_polynomial_jacobians_match_central_differences(cam, cf, X, Y):
    u, J, Jw = project(cam, X, Y, lens_coeffs=cf, get_gradients=True)
    assert J.shape == (X.size, N_POLY)

    def f(q):
        c = CameraParams.from_vector(cam.id, q[:5], width_px=cam.width_px)
        return project(c, X, Y, lens_coeffs=q[5:])

    _assert_jacobian(J, _central(f, np.r_[cam.to_vector()[:5], cf], STEP))
    h = STEP_W_MM
    Jw_fd = np.stack([(project(cam, X + h, Y, cf) - project(cam, X - h, Y, cf)) / (2 * h),
                      (project(cam, X, Y + h, cf) - project(cam, X, Y - h, cf)) / (2 * h)], axis=1)
    np.testing.assert_allclose(Jw, Jw_fd, rtol=1e-7, atol=1e-8)
    # the ma2014 Jacobians are its columns alpha … tz, c2 … c_d
    Jm, Jmw = ma2014_jacobians(cam, cf, X, Y, 4)
    np.testing.assert_array_equal(Jm, J[:, [0, 1, 2, 3, 4, 7, 8, 9]])
    np.testing.assert_array_equal(Jmw, Jw)


@pytest.mark.parametrize("cam,cf,X,Y", CASES)
def test_optimiser_kernels_equal_the_projection_bit_for_bit(cam, cf, X, Y):
    """refine's numba kernels loop the same scalar definition: equal, not merely close."""
    u, J, Jw = project(cam, X, Y, get_gradients=True)
    u_obs = u + np.linspace(-1, 1, u.size)
    r, J_opt = residual_jacobian(cam.to_vector(), cam.sign, X, Y, u_obs)
    np.testing.assert_array_equal(r, u - u_obs)
    np.testing.assert_array_equal(J_opt, J)
    np.testing.assert_array_equal(jacobian_params(cam, X, Y), J)
    np.testing.assert_array_equal(jacobian_world(cam, X, Y), Jw)


def test_value_is_eq1_as_written_and_nan_behind():
    """u' = alpha (x + x² (k0 + x (k1 + k2 x²))) + u0 with x = X_c / Z_c, in numpy; NaN behind."""
    cam, cf, X, Y = CASES[0]
    s, c = math.sin(cam.theta_rad), math.cos(cam.theta_rad)
    x = (-s * X + c * Y + cam.tx_mm) / (cam.sign * (c * X + s * Y) + cam.tz_mm)
    x2 = x * x
    want = cam.alpha_px * (x + x2 * (cam.k0 + x * (cam.k1 + cam.k2 * x2))) + cam.u0_px
    np.testing.assert_array_equal(project(cam, X, Y), want)
    want = cam.alpha_px * np.polynomial.polynomial.polyval(x, cf) + cam.u0_px
    np.testing.assert_array_equal(project(cam, X, Y, cf), want)
    far = 3.0 * cam.center_w_mm      # beyond the centre (Z_c = 0) from the origin (Z_c = tz)
    assert np.isnan(project(cam, far[0], far[1])) and project(cam, 0.0, 0.0).shape == ()
    assert project(cam, X.reshape(5, 10), 0.0).shape == (5, 10)
