"""The one projection of a line-scan camera, with its Jacobian (Eq. 1, 2, 7, 8).

SYNOPSIS::

    from calib.model import TABLE1
    from calib.projection import project
    u_px = project(TABLE1[0], X_w_mm, Y_w_mm)                              # Eq. 7 lens
    u_px, J_params, J_world = project(TABLE1[0], X_w_mm, Y_w_mm, get_gradients=True)
    u_px, J_params, J_world = project(cam, X_w_mm, Y_w_mm, lens_coeffs=c, get_gradients=True)

A world point ``(X_w, Y_w)`` (mm) of the viewing plane goes through Eq. 2 to
``(X_c, Z_c)``, through the pinhole (Eq. 1) to x̃ = X_c / Z_c, through the lens
to x̃' (Eq. 7, or a lens polynomial of :mod:`calib.lens`) and through Eq. 8 to
``u' = alpha x̃' + u0`` (px). Signs, units and the parameter order:
``docs/conventions.md``.

Everything that projects uses the scalar kernels :func:`eq7_point` and
:func:`poly_point` (numba, inlined): this module's :func:`project` (what
:func:`calib.model.project`, :func:`calib.model.jacobian_params` and
:func:`calib.model.jacobian_world`, hence :mod:`calib.uncertainty`,
:mod:`calib.identifiability` and :mod:`calib.rod_bias` call), the optimiser's
residual and Jacobian kernels (:func:`residuals_eq7`, :func:`jacobian_eq7`, which
:mod:`calib.refine` runs; they live here because numba's cache keys on the file
of the kernel, so an edit of the definition recompiles them) and the ma2014 Jacobians
(:func:`calib.baselines.ma2014.jacobians`). The value uses x̃ = X_c / Z_c as
Eq. 1 writes it; the derivatives reuse the reciprocal ``1 / Z_c`` once (their x̃
is ``X_c · (1 / Z_c)``, within an ulp of the value's). The chain rule, with
``w = alpha p'(x̃) / Z_c``, is

    ∂u'/∂q = w (∂X_c/∂q − x̃ ∂Z_c/∂q)     for q in θ, tx, tz, X_w, Y_w (Eq. 2)
    ∂u'/∂alpha = x̃',  ∂u'/∂u0 = 1,  ∂u'/∂(lens) = alpha ∂x̃'/∂(lens)

checked against central differences in ``tests/test_projection.py``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .numba_cache import readonly

#: Columns of ``J_params`` with the Eq. 7 lens: alpha, u0, θ, tx, tz, k0, k1, k2.
N_EQ7 = 8
#: Columns of ``J_params`` with a lens polynomial: alpha, u0, θ, tx, tz, c0 … c5.
N_POLY = 11


@njit(cache=True, inline="always")
def eq7_point(a, u0, s, c, g, tx, tz, k0, k1, k2, X, Y):
    """u' of one point with the Eq. 7 lens and its 10 derivatives (scalars; module doc).

    Arguments: alpha (px), u0 (px), sin θ, cos θ, the sign g of Eq. 2, tx, tz (mm),
    k0, k1, k2, and the world point X, Y (mm). Returns ``(u, du/dalpha, du/dθ,
    du/dtx, du/dtz, du/dk0, du/dk1, du/dk2, du/dX_w, du/dY_w)`` (du/du0 = 1); units
    px per unit of each (θ in rad). A point behind the camera is not flagged here.
    """
    Xc = -s * X + c * Y + tx
    Zc = g * (c * X + s * Y) + tz
    x = Xc / Zc
    x2 = x * x
    u = a * (x + x2 * (k0 + x * (k1 + k2 * x2))) + u0
    iz = 1.0 / Zc
    x = Xc * iz
    x2 = x * x
    x3 = x2 * x
    w = a * (1.0 + 2.0 * k0 * x + 3.0 * k1 * x2 + 5.0 * k2 * x2 * x2) * iz
    return (u, x + k0 * x2 + k1 * x3 + k2 * x3 * x2,
            w * ((-c * X - s * Y) - x * (g * (-s * X + c * Y))), w, -w * x,
            a * x2, a * x3, a * x3 * x2,
            w * (-s - x * (g * c)), w * (c - x * (g * s)))


@njit(cache=True, inline="always")
def poly_point(a, u0, s, c, g, tx, tz, cf, X, Y):
    """u' of one point through lens polynomial ``cf`` (shape (6,)) and its derivatives.

    As :func:`eq7_point`; returns ``(u, du/dalpha, du/dθ, du/dtx, du/dtz, du/dX_w,
    du/dY_w, x̃)``; du/dc_j = alpha x̃^j. The value is Horner's rule from c5 down
    (the rounding of :func:`calib.lens.evaluate`).
    """
    Xc = -s * X + c * Y + tx
    Zc = g * (c * X + s * Y) + tz
    x = Xc / Zc
    u = a * (((((cf[5] * x + cf[4]) * x + cf[3]) * x + cf[2]) * x + cf[1]) * x + cf[0]) + u0
    iz = 1.0 / Zc
    x = Xc * iz
    xd = ((((cf[5] * x + cf[4]) * x + cf[3]) * x + cf[2]) * x + cf[1]) * x + cf[0]
    dp = (((5.0 * cf[5] * x + 4.0 * cf[4]) * x + 3.0 * cf[3]) * x + 2.0 * cf[2]) * x + cf[1]
    w = a * dp * iz
    return (u, xd, w * ((-c * X - s * Y) - x * (g * (-s * X + c * Y))), w, -w * x,
            w * (-s - x * (g * c)), w * (c - x * (g * s)), x)


@njit(cache=True)
def _project_eq7(q, X, Y, u, J, Jw, want):
    a, u0, s, c, g, tx, tz, k0, k1, k2 = q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], \
        q[8], q[9]
    for i in range(X.size):
        r = eq7_point(a, u0, s, c, g, tx, tz, k0, k1, k2, X[i], Y[i])
        behind = not (g * (c * X[i] + s * Y[i]) + tz > 0.0)
        u[i] = np.nan if behind else r[0]
        if want:
            J[i, 0], J[i, 1], J[i, 2], J[i, 3], J[i, 4] = r[1], 1.0, r[2], r[3], r[4]
            J[i, 5], J[i, 6], J[i, 7] = r[5], r[6], r[7]
            Jw[i, 0], Jw[i, 1] = r[8], r[9]


@njit(cache=True)
def _project_poly(q, cf, X, Y, u, J, Jw, want):
    a, u0, s, c, g, tx, tz = q[0], q[1], q[2], q[3], q[4], q[5], q[6]
    for i in range(X.size):
        r = poly_point(a, u0, s, c, g, tx, tz, cf, X[i], Y[i])
        behind = not (g * (c * X[i] + s * Y[i]) + tz > 0.0)
        u[i] = np.nan if behind else r[0]
        if want:
            J[i, 0], J[i, 1], J[i, 2], J[i, 3], J[i, 4] = r[1], 1.0, r[2], r[3], r[4]
            x = r[7]
            p = a
            for j in range(6):
                J[i, 5 + j] = p
                p *= x
            Jw[i, 0], Jw[i, 1] = r[5], r[6]


@njit(cache=True)
def residuals_eq7(p, g, X, Y, u, out):
    """Residuals of Eq. 14, ``u'(p; X, Y) − u``, into ``out`` (N,), px (the optimiser's kernel).

    ``p``: (8,) in ``PARAM_NAMES`` order (θ in rad); ``g``: sign of Eq. 2 (float);
    ``X, Y`` (N,) mm, ``u`` (N,) px. Behind-camera points are not flagged.
    """
    a, u0, th, tx, tz, k0, k1, k2 = p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]
    s, c = math.sin(th), math.cos(th)
    for i in range(X.size):
        out[i] = eq7_point(a, u0, s, c, g, tx, tz, k0, k1, k2, X[i], Y[i])[0] - u[i]


@njit(cache=True)
def jacobian_eq7(p, g, X, Y, J):
    """∂u'/∂p into ``J[:, :8]`` (N, ≥ 8), as :func:`residuals_eq7` takes its arguments."""
    a, u0, th, tx, tz, k0, k1, k2 = p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]
    s, c = math.sin(th), math.cos(th)
    for i in range(X.size):
        r = eq7_point(a, u0, s, c, g, tx, tz, k0, k1, k2, X[i], Y[i])
        J[i, 0], J[i, 1], J[i, 2], J[i, 3] = r[1], 1.0, r[2], r[3]
        J[i, 4], J[i, 5], J[i, 6], J[i, 7] = r[4], r[5], r[6], r[7]


def project(cam, X_w, Y_w, lens_coeffs=None, get_gradients=False):
    """Observed pixel u' of world points (Eq. 2, 7, 8), optionally with its Jacobians.

    Parameters
    ----------
    cam : calib.model.CameraParams
        alpha, u0, θ, tx, tz, and k0, k1, k2 (used unless ``lens_coeffs`` is given).
    X_w, Y_w : array-like, broadcastable shapes
        World points in the viewing plane, mm.
    lens_coeffs : array-like, shape (6,), optional
        A lens polynomial ``(c0, …, c5)`` (:mod:`calib.lens`) instead of Eq. 7.
    get_gradients : bool
        Also return the Jacobians.

    Returns
    -------
    u_px : ndarray, broadcast shape of ``X_w, Y_w``
        Distorted pixel coordinate, px; NaN where ``Z_c <= 0`` (behind the camera).
    J_params : ndarray, shape (N, 8) or (N, 11)
        Only with ``get_gradients``: ∂u'/∂(alpha, u0, θ, tx, tz, k0, k1, k2), or with
        ``lens_coeffs`` ∂u'/∂(alpha, u0, θ, tx, tz, c0, …, c5); N = the points, flattened;
        px per unit (θ in rad). Not NaN behind the camera.
    J_world : ndarray, shape (N, 2)
        Only with ``get_gradients``: ∂u'/∂(X_w, Y_w), px/mm.
    """
    X, Y = np.broadcast_arrays(np.asarray(X_w, dtype=float), np.asarray(Y_w, dtype=float))
    shape = X.shape
    # read-only views: one compiled specialisation of each kernel (calib.numba_cache)
    X, Y = (readonly(np.ascontiguousarray(a).reshape(-1)) for a in (X, Y))
    n = X.size
    s, c = math.sin(cam.theta_rad), math.cos(cam.theta_rad)
    q = [cam.alpha_px, cam.u0_px, s, c, float(cam.sign), cam.tx_mm, cam.tz_mm]
    u = np.empty(n)
    m = N_EQ7 if lens_coeffs is None else N_POLY
    J = np.empty((n if get_gradients else 0, m))
    Jw = np.empty((n if get_gradients else 0, 2))
    if lens_coeffs is None:
        _project_eq7(np.array(q + [cam.k0, cam.k1, cam.k2]), X, Y, u, J, Jw, get_gradients)
    else:
        cf = readonly(np.ascontiguousarray(lens_coeffs, dtype=float))
        _project_poly(np.array(q), cf, X, Y, u, J, Jw, get_gradients)
    u = u.reshape(shape) if shape else u[0]
    return (u, J, Jw) if get_gradients else u
