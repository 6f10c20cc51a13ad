"""Imaging model (Eq. 2, 7, 8): Jacobians against finite differences, round trips."""

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from calib import distortion, lens
from calib.model import (
    PARAM_NAMES,
    TABLE1,
    CameraParams,
    H_from_params,
    jacobian_params,
    jacobian_world,
    params_from_H,
    project,
    undistorted_x,
)
from calib.refine import residual_jacobian
from calib.synthetic import TABLE2_POINTS, target_points


def _grid():
    X, Y = np.meshgrid(np.linspace(-500, 500, 11), np.linspace(-400, 400, 9))
    return X.ravel(), Y.ravel()


def _central_diff(f, x0, h):
    cols = []
    for i in range(x0.size):
        e = np.zeros_like(x0)
        e[i] = h[i]
        cols.append((f(x0 + e) - f(x0 - e)) / (2 * h[i]))
    return np.stack(cols, axis=-1)


# Steps: relative 1e-6 of each parameter's size; central differences are then
# accurate to ~h² |u'''| + eps |u| / h, i.e. about 1e-6 px of a ~1000 px value.
STEP = np.array([1e-3, 1e-3, 1e-7, 1e-4, 1e-3, 1e-6, 1e-6, 1e-6])


@pytest.mark.parametrize("cam", TABLE1, ids=["cam1", "cam2"])
def test_jacobian_params_matches_finite_differences(cam):
    X, Y = _grid()
    J = jacobian_params(cam, X, Y)

    def f(p):
        return project(CameraParams.from_vector(cam.id, p), X, Y)

    J_fd = _central_diff(f, cam.to_vector(), STEP)
    scale = np.abs(J).max(axis=0)
    np.testing.assert_allclose(J / scale, J_fd / scale, atol=1e-6, err_msg=str(PARAM_NAMES))


@pytest.mark.parametrize("cam", TABLE1, ids=["cam1", "cam2"])
def test_jacobian_world_matches_finite_differences(cam):
    X, Y = _grid()
    J = jacobian_world(cam, X, Y)
    h = 1e-4
    dX = (project(cam, X + h, Y) - project(cam, X - h, Y)) / (2 * h)
    dY = (project(cam, X, Y + h) - project(cam, X, Y - h)) / (2 * h)
    np.testing.assert_allclose(J, np.stack([dX, dY], 1), rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("cam", TABLE1, ids=["cam1", "cam2"])
def test_refine_residual_jacobian_equals_model(cam):
    X, Y = _grid()
    u = project(cam, X, Y)
    r, J = residual_jacobian(cam.to_vector(), cam.sign, X, Y, u + 0.25)
    np.testing.assert_allclose(r, -0.25, atol=1e-9)
    np.testing.assert_allclose(J, jacobian_params(cam, X, Y), rtol=1e-13, atol=1e-10)


@pytest.mark.parametrize("cam", TABLE1, ids=["cam1", "cam2"])
def test_project_undistort_round_trip(cam):
    X, Y = _grid()
    u = project(cam, X, Y)
    x_back = undistorted_x(cam, u)
    from calib.model import camera_coords
    X_c, Z_c = camera_coords(cam, X, Y)
    np.testing.assert_allclose(x_back, X_c / Z_c, rtol=0, atol=1e-12)


def _coef(lim):
    # realistic magnitudes, exactly 0, or negligibly tiny (found by hypothesis once)
    return st.one_of(st.just(0.0), st.floats(1e-8, lim), st.floats(-lim, -1e-8),
                     st.floats(-1e-200, 1e-200))


@given(st.floats(-0.75, 0.75), _coef(0.02), _coef(0.1), _coef(0.25))
def test_distort_undistort_round_trip(x, k0, k1, k2):
    k = (k0, k1, k2)
    lo, hi = lens.invertible_interval(lens.eq7_coeffs(k))     # the one invertible interval
    assume(lo < x < hi)
    xd = distortion.distort(x, k)
    assert abs(distortion.undistort(xd, k) - x) <= 1e-12


@pytest.mark.parametrize("k", [(0.0, -0.0625, 3.814468672393072e-213), (0.0, 0.0, 2.2e-311),
                               (0.0, 0.03125, -1.87e-31)])
def test_undistort_tiny_leading_coefficient(k):
    for x in (-0.7, 0.1, 0.7):
        assert abs(distortion.undistort(distortion.distort(x, k), k) - x) <= 1e-12


@pytest.mark.parametrize("cam", TABLE1, ids=["cam1", "cam2"])
def test_H_round_trip(cam):
    back = params_from_H(cam.id, 3.7 * H_from_params(cam))
    np.testing.assert_allclose(back.to_vector()[:5], cam.to_vector()[:5], rtol=1e-13,
                               atol=1e-12)


def test_table1_rig_sees_the_field():
    pts = target_points()
    for cam in TABLE1:
        u = project(cam, np.r_[pts.X_w, TABLE2_POINTS[:, 0]], np.r_[pts.Y_w, TABLE2_POINTS[:, 1]])
        assert np.all((u > -0.5) & (u < cam.width_px - 0.5))
