"""calib.lm: MINPACK through ``leastsq`` gives ``least_squares(method="lm")``'s iterates bit
for bit (the same ``lmder``, the same arguments), on the fits the project runs."""

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from calib.lm import least_squares_lm
from calib.model import TABLE1
from calib.refine import LM_TOL, X_SCALE, residual_jacobian


def _gauss(x, A, c, s, b):
    return A * np.exp(-0.5 * ((x - c) / s) ** 2) + b


def _gauss_jac(x, A, c, s, b):
    e = np.exp(-0.5 * ((x - c) / s) ** 2)
    return np.column_stack([e, A * e * (x - c) / s**2, A * e * (x - c) ** 2 / s**3,
                            np.ones_like(x)])


def _reference(fun, x0, jac, x_scale, **kw):
    # what calib.lm did before: least_squares itself, with the same guard column
    x0 = np.asarray(x0, float)
    n, m = x0.size, np.asarray(fun(x0)).size
    extra = max(0, n + 1 - m)
    res = least_squares(
        lambda q: np.concatenate([fun(q[:-1]), np.zeros(extra)]), np.append(x0, 0.0),
        jac=lambda q: np.concatenate([np.concatenate([jac(q[:-1]), np.zeros((m, 1))], 1),
                                      np.zeros((extra, n + 1))]),
        method="lm", x_scale=np.append(np.broadcast_to(x_scale, (n,)), 1.0), **kw)
    return res.x[:-1], res.fun[:m], res.nfev, res.njev, res.status


def _eq14(noise_px, seed, start_rel=1e-3):
    cam = TABLE1[0]
    rng = np.random.default_rng(seed)
    X = np.linspace(-500, 500, 40)
    Y = np.tile([-400.0, 0.0, 400.0, 200.0], 10)
    u = residual_jacobian(cam.to_vector(), 1, X, Y, np.zeros(40))[0]
    u = u + noise_px * rng.standard_normal(40)
    p0 = cam.to_vector() * (1 + start_rel * rng.standard_normal(8))
    return (lambda p: residual_jacobian(p, 1, X, Y, u)[0],
            lambda p: residual_jacobian(p, 1, X, Y, u)[1], p0)


CASES = {
    "eq14 noisy": lambda: (*_eq14(0.43, 1), X_SCALE, LM_TOL | {"max_nfev": 5000}),
    "eq14 exact": lambda: (*_eq14(0.0, 2), X_SCALE, LM_TOL | {"max_nfev": 5000}),
    "eq14 far start": lambda: (*_eq14(0.43, 4, 3e-2), X_SCALE, LM_TOL | {"max_nfev": 5000}),
    "eq14 budget spent": lambda: (*_eq14(0.43, 3), X_SCALE, LM_TOL | {"max_nfev": 3}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_the_same_bits_as_least_squares(case):
    fun, jac, p0, scale, kw = CASES[case]()
    res = least_squares_lm(fun, p0, jac, x_scale=scale, **kw)
    x, f, nfev, njev, status = _reference(fun, p0, jac, scale, **kw)
    assert np.array_equal(res.x, x) and np.array_equal(res.fun, f)
    assert (res.nfev, res.njev, res.status) == (nfev, njev, status)
    assert res.success == (status > 0)


@pytest.mark.parametrize("n_pixels", [3, 7])
def test_a_gaussian_fit_and_fewer_residuals_than_unknowns(n_pixels):
    """A 4-parameter Gaussian fit, as the detector's; over 3 pixels, padded with zero rows."""
    x = np.arange(-3.0, 4.0)[:n_pixels]
    y = _gauss(x, 1.0, 0.3, 0.8, 0.0) + 1e-3 * np.cos(7 * x)
    fun = lambda q: _gauss(x, *q) - y          # noqa: E731
    jac = lambda q: _gauss_jac(x, *q)          # noqa: E731
    kw = dict(xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=200)
    res = least_squares_lm(fun, [1.0, 0.0, 1.0, 0.0], jac, **kw)
    ref = _reference(fun, [1.0, 0.0, 1.0, 0.0], jac, 1.0, **kw)
    assert np.array_equal(res.x, ref[0]) and np.array_equal(res.fun, ref[1])
    assert (res.nfev, res.njev, res.status) == ref[2:]


def test_non_finite_start_raises_as_least_squares_does():
    with pytest.raises(ValueError, match="not finite in the initial point"):
        least_squares_lm(lambda q: np.array([math.nan, 1.0, 2.0]), [0.0], lambda q: np.ones((3, 1)))
    with pytest.raises(ValueError, match="x_scale"):
        least_squares_lm(lambda q: q - 1, [0.0, 0.0], lambda q: np.eye(2), x_scale=[1.0, 0.0])
    with pytest.raises(ValueError, match="machine epsilon"):
        least_squares_lm(lambda q: q - 1, [0.0, 0.0], lambda q: np.eye(2), ftol=1e-17)
