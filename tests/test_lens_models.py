"""The lens triplet of calib.lens_models: one signature, round trips, Jacobians against central
differences, shapes over batch sizes, and agreement with the projection's lens columns."""

import inspect

import numpy as np
import pytest

from calib import distortion, lens
from calib.errors import InputError
from calib.lens_models import Eq7Lens, PolynomialLens
from calib.methods import METHODS
from calib.model import TABLE1, camera_coords
from calib.projection import project

EQ7 = lens.eq7_coeffs(TABLE1[0].k)
CUBIC = np.array([0.0, 1.0, 0.01, -0.06, 0.0, 0.0])
QUINTIC = np.array([0.001, 0.98, 0.01, -0.06, 0.02, -0.1])
CASES = [(Eq7Lens(), EQ7), (Eq7Lens(), lens.eq7_coeffs(TABLE1[1].k)), (PolynomialLens(), CUBIC),
         (PolynomialLens(), QUINTIC), (PolynomialLens(), EQ7)]
IDS = ["eq7-cam1", "eq7-cam2", "poly-cubic", "poly-quintic", "poly-eq7"]


def test_every_lens_model_has_the_triplet_with_one_signature():
    for name in ("distort", "undistort", "jacobian"):
        lenses = [e.lens for e in METHODS.values()]
        sigs = {str(inspect.signature(getattr(type(m), name))) for m in lenses}
        assert len(sigs) == 1, (name, sigs)


@pytest.mark.parametrize("lm,c", CASES, ids=IDS)
def test_distort_undistort_round_trip_inside_the_invertible_interval(lm, c):
    lo, hi = lens.invertible_interval(c)
    x = np.linspace(max(lo, -1.0), min(hi, 1.0), 2001)
    np.testing.assert_allclose(lm.undistort(lm.distort(x, c), c), x, rtol=0, atol=1e-12)
    beyond = lm.distort(np.array([lo, hi]) * (1 + 1e-6), c)
    assert np.isnan(lm.undistort(beyond, c)[np.isfinite([lo, hi])]).all()


@pytest.mark.parametrize("lm,c", CASES, ids=IDS)
def test_jacobian_matches_central_differences(lm, c):
    x, h = np.linspace(-0.7, 0.7, 29), 1e-6
    dx, dl = lm.jacobian(x, c)
    np.testing.assert_allclose(dx, (lm.distort(x + h, c) - lm.distort(x - h, c)) / (2 * h),
                               rtol=0, atol=1e-9)
    idx = {"k0": 2, "k1": 3, "k2": 5} if isinstance(lm, Eq7Lens) else \
        {f"c{j}": j for j in range(2, 6)}
    assert dl.shape == (x.size, len(lm.lens_params))
    for col, name in enumerate(lm.lens_params):
        e = np.zeros(6)
        e[idx[name]] = h
        fd = (lm.distort(x, c + e) - lm.distort(x, c - e)) / (2 * h)
        np.testing.assert_allclose(dl[:, col], fd, rtol=0, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("shape", [(), (1,), (7,), (3, 4)])
@pytest.mark.parametrize("lm,c", CASES[::2], ids=IDS[::2])
def test_shapes_over_batch_sizes(lm, c, shape):
    x = np.full(shape, 0.3)
    assert np.shape(lm.distort(x, c)) == shape and np.shape(lm.undistort(x, c)) == shape
    dx, dl = lm.jacobian(x, c)
    assert np.shape(dx) == shape and dl.shape == shape + (len(lm.lens_params),)


def test_eq7_lens_is_the_closed_form_and_refuses_other_polynomials():
    x = np.linspace(-0.7, 0.7, 15)
    np.testing.assert_array_equal(Eq7Lens().distort(x, EQ7), distortion.distort(x, TABLE1[0].k))
    with pytest.raises(InputError, match="Eq. 7 lens"):
        Eq7Lens().distort(x, QUINTIC)


@pytest.mark.parametrize("lm,c", [CASES[0], CASES[3]], ids=["eq7", "poly"])
def test_triplet_agrees_with_the_projections_lens_columns(lm, c):
    """alpha ∂x̃'/∂(lens) of the triplet are the lens columns of calib.projection's J."""
    cam = TABLE1[0]
    X, Y = np.meshgrid(np.linspace(-500, 500, 11), np.linspace(-400, 400, 9))
    X, Y = X.ravel(), Y.ravel()
    x = np.divide(*camera_coords(cam, X, Y))
    _, dl = lm.jacobian(x, c)
    if isinstance(lm, Eq7Lens):
        J = project(cam, X, Y, get_gradients=True)[1][:, 5:8]
    else:
        J = project(cam, X, Y, lens_coeffs=c, get_gradients=True)[1][:, 7:11]
    np.testing.assert_allclose(J, cam.alpha_px * dl, rtol=1e-13, atol=1e-12)
