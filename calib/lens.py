"""The 1-D lens polynomial of a line-scan camera: one home for Eq. 5–8's lens.

SYNOPSIS::

    from calib import lens
    c = lens.eq7_coeffs((k0, k1, k2))            # Eq. 7 as (0, 1, k0, k1, 0, k2)
    x = lens.normalised(X_c_mm, Z_c_mm)          # x̃ = X_c / Z_c (Eq. 1), NaN behind
    xd = lens.evaluate(c, x)                     # x̃' = p(x̃)
    x_lo, x_hi = lens.invertible_interval(c)     # THE interval where p is inverted
    x_back = lens.undistort(cam, u_px, c)        # x̃ of observed pixels (NaN off range)
    x_back = lens.invert(c, xd)                  # x̃ of x̃' (NaN outside p(x_lo) … p(x_hi))

A lens maps the undistorted normalised coordinate x̃ = X_c / Z_c to the
observed one x̃' = (u' − u0) / alpha (Eq. 8)::

    x̃' = p(x̃) = c0 + c1 x̃ + c2 x̃² + c3 x̃³ + c4 x̃⁴ + c5 x̃⁵      coeffs = (c0, …, c5)

Eq. 7 is ``(0, 1, k0, k1, 0, k2)`` (:func:`eq7_coeffs`; its closed forms,
written out for speed and exact rounding, are in :mod:`calib.distortion`); the
Ma et al. (2014) baseline is a cubic ``(0, 1, c2, c3, 0, 0)``
(:mod:`calib.baselines.ma2014`). :mod:`calib.lens_models` gives each of them
the small interface the stereo model uses.

**One inversion, one interval.** A lens is inverted only inside
:func:`invertible_interval`: around the axis, up to where the slope p' falls
below :data:`MIN_SLOPE` times its value c1 on the axis (at a fold, p' = 0
(:func:`monotonic_interval`), the inverse does not exist; near one it amplifies
pixel errors without bound), and within ``|x̃| <=`` :data:`X_MAX`.
:func:`inverse_setup` prepares, once per lens and range of x̃', the bracket and
a table of the inverse; :func:`invert_point` (numba) starts Newton from the table
and falls back to Newton safeguarded by bisection. It is the only inversion:
:func:`undistort` (pixels of a camera), :func:`invert` (x̃' alone, what
:func:`calib.distortion.undistort` runs) and :mod:`calib.triangulate`'s kernel
call it; :func:`check_invertible` is the one test of a lens over a sensor
(:func:`calib.distortion.check_invertible`, :mod:`calib.rig`, :mod:`sim.sensor`).
The Dr.Jit copy in :mod:`sim.sensor` is pinned to it by ``tests/test_render.py``.
Units and signs: ``docs/conventions.md``.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numba import njit

from . import horner
from .errors import DistortionNotInvertibleError, InputError
from .numba_cache import readonly

#: Number of lens coefficients (c0 … c5).
N_COEFFS = 6
#: The identity lens x̃' = x̃.
IDENTITY = (0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
#: |x̃| beyond which a lens is not considered (84° off axis): the inverse is sought inside.
X_MAX = 10.0
#: Smallest usable slope dx̃'/dx̃, relative to its value c1 on the axis (``Status.NOT_INVERTIBLE``).
MIN_SLOPE = 1e-3
#: Samples of p' and p'' along [0, x_end] when looking for the first slope below
#: :data:`MIN_SLOPE` and for the Newton constant K: 2¹² intervals, fine enough that a
#: degree-5 polynomial's slope cannot dip below the threshold and back between two.
SLOPE_SAMPLES = 4097
#: Intervals of the table of the inverse that gives the kernel's Newton its start.
TABLE_INTERVALS = 512
#: Relative size below which a leading coefficient of p' is dropped before root finding
#: (a 1e-300 coefficient would make the companion matrix overflow).
NEGLIGIBLE = 1e-30
#: A complex root of p' with |imag| below this (relative) counts as real: the slope nearly
#: vanishes there, so it bounds the monotonic interval.
REAL_ROOT_TOL = 1e-9
#: Newton tolerance of the inversion on x̃ (normalised units).
UNDISTORT_TOL = 1e-12
#: Iterations of the safeguarded Newton of :func:`invert_point` before it reports failure.
MAX_ITER = 100


def eq7_coeffs(k) -> np.ndarray:
    """Eq. 7's distortion ``k = (k0, k1, k2)`` as lens coefficients ``(0, 1, k0, k1, 0, k2)``."""
    k0, k1, k2 = k
    return np.array([0.0, 1.0, k0, k1, 0.0, k2])


def check_coeffs(coeffs, camera_id) -> np.ndarray:
    """``coeffs`` as a float64 array of shape (6,); InputError unless 6 finite numbers."""
    try:
        c = np.asarray(coeffs, dtype=float)
    except (TypeError, ValueError):
        c = None
    if c is None or c.shape != (N_COEFFS,) or not np.all(np.isfinite(c)):
        raise InputError(f"camera {camera_id}: lens coeffs must be 6 finite numbers, "
                         f"got {coeffs!r}")
    return c


def normalised(X_c, Z_c):
    """x̃ = X_c / Z_c of camera-frame points (Eq. 1), NaN where ``Z_c <= 0`` (behind).

    ``X_c, Z_c``: array-like, broadcastable shapes, mm. The one place a point is
    put through the pinhole: :func:`calib.model.project`, :func:`sim.geometry.project_3d`.
    """
    X_c = np.asarray(X_c, dtype=float)
    Z_c = np.asarray(Z_c, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(Z_c > 0, X_c / Z_c, np.nan)


def evaluate(coeffs, x):
    """x̃' = Σ c_j x̃^j for an array ``x`` (any shape); ``coeffs`` shape (6,)."""
    return np.polynomial.polynomial.polyval(np.asarray(x, dtype=float), coeffs)


def derivative(coeffs, x, order: int = 1):
    """The ``order``-th derivative of p at ``x`` (any shape)."""
    c = np.polynomial.polynomial.polyder(np.asarray(coeffs, dtype=float), order)
    return np.polynomial.polynomial.polyval(np.asarray(x, dtype=float), c)


def monotonic_interval(coeffs) -> tuple[float, float]:
    """Largest interval ``(x_lo, x_hi)`` around 0 on which p increases.

    The bounds are the real roots of dx̃'/dx̃ nearest 0 on each side (``±inf``
    where there is none). A double root (tangent) bounds it too: the inverse's
    derivative is infinite there.

    Raises
    ------
    DistortionNotInvertibleError
        If ``c1 = dx̃'/dx̃ (0) <= 0``.
    """
    c = np.asarray(coeffs, dtype=float)
    if c[1] <= 0.0:
        raise DistortionNotInvertibleError(
            f"lens polynomial has slope c1 = {c[1]:.6g} <= 0 at the optical axis")
    d = c[1:] * np.arange(1, N_COEFFS)             # derivative, ascending powers
    # drop top terms that are negligible for |x| <= X_MAX; their roots lie far beyond any
    # field of view
    size = np.abs(d) * float(X_MAX) ** np.arange(N_COEFFS - 1)
    top = int(np.flatnonzero(size > NEGLIGIBLE * size.max())[-1])
    roots = np.polynomial.polynomial.polyroots(d[:top + 1]) if top > 0 else np.array([])
    real = roots[np.abs(roots.imag) <= REAL_ROOT_TOL * np.maximum(1.0, np.abs(roots.real))].real
    pos, neg = real[real > 0], real[real < 0]
    return (float(neg.max()) if neg.size else -math.inf,
            float(pos.min()) if pos.size else math.inf)


def invertible_interval(coeffs) -> tuple[float, float]:
    """The interval ``(x_lo, x_hi)`` around 0 where p is inverted (module docstring).

    Where ``p' >= MIN_SLOPE · c1`` (:data:`MIN_SLOPE`) and ``|x̃| <=`` :data:`X_MAX`;
    inside :func:`monotonic_interval`. ``coeffs`` shape (6,); raises
    DistortionNotInvertibleError if ``c1 <= 0``. Cached per coefficients' bits (every rig
    that is built checks its cameras' lenses: ~1 ms each).
    """
    c = np.asarray(coeffs, dtype=float)
    return _invertible_interval(c.tobytes()) if c.shape == (N_COEFFS,) else _interval_of(c)


@lru_cache(maxsize=256)
def _invertible_interval(bits: bytes) -> tuple[float, float]:
    return _interval_of(np.frombuffer(bits, dtype=float))


def _interval_of(c) -> tuple[float, float]:
    m_lo, m_hi = monotonic_interval(c)
    m_lo, m_hi = max(m_lo, -X_MAX), min(m_hi, X_MAX)
    thr = MIN_SLOPE * c[1]
    d = horner.derivative_coeffs(c)
    out = []
    for end in (m_lo, m_hi):
        xs = np.linspace(0.0, end, SLOPE_SAMPLES)
        below = np.flatnonzero(derivative(c, xs) < thr)
        if below.size == 0:
            out.append(end)
            continue
        j = int(below[0])
        f = lambda x: horner.horner(d, x) - thr  # noqa: E731
        out.append(_brentq(f, xs[j - 1], xs[j], xtol=1e-15))
    return out[0], out[1]


def _brentq(f, a, b, **kw) -> float:
    from scipy.optimize import brentq  # ~0.5 s to import: paid only by a lens that needs it
    return brentq(f, a, b, **kw)


def check_invertible(coeffs, xd_lo: float, xd_hi: float, what: str = "lens") -> tuple:
    """Raise DistortionNotInvertibleError unless p is invertible over all of ``[xd_lo, xd_hi]``.

    That is, unless ``p(invertible_interval)`` contains the range of x̃' (for a camera
    :meth:`calib.model.CameraParams.xd_range`): then :func:`usable_u_range` is the whole
    sensor. Returns :func:`invertible_interval`.
    """
    c = np.asarray(coeffs, dtype=float)
    x_lo, x_hi = invertible_interval(c)
    img_lo, img_hi = float(evaluate(c, x_lo)), float(evaluate(c, x_hi))
    if not (img_lo <= xd_lo and xd_hi <= img_hi):
        raise DistortionNotInvertibleError(
            f"{what} is not invertible over the field of view: its slope dx'/dx falls below "
            f"{MIN_SLOPE:g} of its value on the axis (or it folds, dx'/dx <= 0) at "
            f"x={x_lo if img_lo > xd_lo else x_hi:.4g} (distorted range [{xd_lo:.4g}, "
            f"{xd_hi:.4g}], invertible range [{img_lo:.4g}, {img_hi:.4g}])")
    return x_lo, x_hi


def preimage(coeffs, xd: float, m_lo: float, m_hi: float) -> float:
    """x in the increasing stretch ``(m_lo, m_hi)`` (bounds may be ±inf) with p(x) = xd."""
    c = tuple(float(v) for v in np.asarray(coeffs, dtype=float))
    f = lambda x: horner.horner(c, x) - xd  # noqa: E731
    a, b = max(-1.0, m_lo), min(1.0, m_hi)
    while f(a) > 0:             # p(m_lo) < xd (checked) and p → −inf where unbounded
        a = max(2.0 * a, m_lo)
    while f(b) < 0:
        b = min(2.0 * b, m_hi)
    return _brentq(f, a, b, xtol=1e-16, maxiter=200)


class InverseSetup(NamedTuple):
    """Constants of one lens on one sensor, from :func:`inverse_setup`.

    Attributes
    ----------
    identity : bool
        The lens is :data:`IDENTITY` (no inversion needed).
    b_lo, b_hi : float
        Newton bracket in x̃: preimage of the usable range, slightly widened.
    K : float
        ``max|p''| / (2 min p')`` over the bracket: Newton's error after a step δ is about K δ².
    table : ndarray, shape (M + 1, 2)
        ``[x̃_j, h / p'(x̃_j)]`` of the inverse at x̃'_j = xd_lo + j h.
    xd_lo, xd_hi : float
        Usable range of x̃' (the sensor's, cut at a fold).
    """

    identity: bool
    b_lo: float
    b_hi: float
    K: float
    table: np.ndarray
    xd_lo: float
    xd_hi: float


@lru_cache(maxsize=64)
def inverse_setup(coeffs: tuple, xd_lo: float, xd_hi: float, camera_id: int) -> InverseSetup:
    """Per-lens constants (:class:`InverseSetup`); checks invertibility over ``[xd_lo, xd_hi]``.

    ``coeffs`` is a tuple of 6 floats (hashable: the result is cached); ``xd_lo,
    xd_hi`` the sensor's range of x̃' (:meth:`calib.model.CameraParams.xd_range`).
    Pixels beyond a fold are not an error here (they get ``Status.NOT_INVERTIBLE``);
    a lens with no usable range on the sensor raises DistortionNotInvertibleError.
    """
    c = np.array(coeffs)
    if coeffs == IDENTITY:
        return InverseSetup(True, xd_lo, xd_hi, 0.0, np.zeros((2, 2)), xd_lo, xd_hi)
    m_lo, m_hi = invertible_interval(c)
    img_lo = float(evaluate(c, m_lo))
    img_hi = float(evaluate(c, m_hi))
    xd_lo, xd_hi = max(xd_lo, img_lo), min(xd_hi, img_hi)
    if not xd_lo < xd_hi:
        raise DistortionNotInvertibleError(
            f"camera {camera_id}: lens polynomial {tuple(float(v) for v in c)} is not "
            f"invertible anywhere on the sensor (usable range x' in [{img_lo:.4g}, "
            f"{img_hi:.4g}])")
    b_lo = preimage(c, xd_lo, m_lo, m_hi)
    b_hi = preimage(c, xd_hi, m_lo, m_hi)
    # widen slightly (staying inside the increasing stretch) so edge pixels are interior
    w = 1e-9 * (b_hi - b_lo) + 1e-12
    b_lo = max(b_lo - w, 0.5 * (b_lo + m_lo)) if math.isfinite(m_lo) else b_lo - w
    b_hi = min(b_hi + w, 0.5 * (b_hi + m_hi)) if math.isfinite(m_hi) else b_hi + w
    xs = np.linspace(b_lo, b_hi, SLOPE_SAMPLES)
    K = 2.0 * np.abs(derivative(c, xs, 2)).max() / (2.0 * derivative(c, xs).min())
    M = TABLE_INTERVALS
    h = (xd_hi - xd_lo) / M
    xt = horner.invert_bisect(c, xd_lo + h * np.arange(M + 1), b_lo, b_hi)
    table = np.stack([xt, h / derivative(c, xt)], axis=1)
    return InverseSetup(False, b_lo, b_hi, float(K), table, xd_lo, xd_hi)


def camera_setup(cam, coeffs) -> InverseSetup:
    """:func:`inverse_setup` of lens ``coeffs`` (shape (6,)) on camera ``cam``'s sensor."""
    c = check_coeffs(coeffs, cam.id)
    return inverse_setup(tuple(float(v) for v in c), *cam.xd_range(), cam.id)


def u_limits(cam, setup: InverseSetup) -> tuple[float, float]:
    """Usable pixel limits ``(u_lo_px, u_hi_px)`` from a setup (exact sensor edges where uncut)."""
    xd_lo, xd_hi = cam.xd_range()
    u_lo = -0.5 if setup.xd_lo <= xd_lo else cam.u0_px + cam.alpha_px * setup.xd_lo
    u_hi = cam.width_px - 0.5 if setup.xd_hi >= xd_hi else cam.u0_px + cam.alpha_px * setup.xd_hi
    return u_lo, u_hi


def usable_u_range(cam, coeffs) -> tuple[float, float]:
    """Pixel range ``(u_lo_px, u_hi_px)`` of camera ``cam``'s sensor that lens ``coeffs`` inverts.

    The whole sensor ``(-0.5, width_px - 0.5)`` for a lens that is increasing
    over it with a slope of at least :data:`MIN_SLOPE` · c1; narrower where it
    folds. Pixels outside it triangulate to ``Status.NOT_INVERTIBLE``.
    """
    return u_limits(cam, camera_setup(cam, coeffs))


@njit(cache=True, inline="always")
def invert_point(xd, c0, c1, c2, c3, c4, c5, b_lo, b_hi, identity, xd_lo, inv_h, K, M, tab):
    """The inversion: x̃ with p(x̃) = xd (scalar, numba); returns (x̃, converged).

    ``c0 … c5``: the lens; the rest from :class:`InverseSetup` (``inv_h = M / (xd_hi −
    xd_lo)``, ``identity`` and ``M`` as floats, ``tab`` its table); ``xd`` in ``[xd_lo,
    xd_hi]``. Cubic Hermite start from the table, one Newton step δ, accepted where the
    predicted error ``K δ²`` is far below :data:`UNDISTORT_TOL`; else Newton safeguarded
    by bisection in ``[b_lo, b_hi]`` to ``|Δx̃| <= UNDISTORT_TOL``. (numba caches a kernel
    by its own file: after editing this, touch ``calib/triangulate.py``, which inlines it.)
    """
    if identity != 0.0:
        return xd, True
    t = (xd - xd_lo) * inv_h
    j = min(max(int(t), 0), int(M) - 1)
    t -= j
    s = 1.0 - t
    x = ((1.0 + 2.0 * t) * tab[j, 0] + t * tab[j, 1]) * s * s \
        + ((3.0 - 2.0 * t) * tab[j + 1, 0] - s * tab[j + 1, 1]) * t * t
    f = ((((c5 * x + c4) * x + c3) * x + c2) * x + c1) * x + c0 - xd
    d = (((5.0 * c5 * x + 4.0 * c4) * x + 3.0 * c3) * x + 2.0 * c2) * x + c1
    step = f / d
    x -= step
    if K * step * step <= 1e-3 * UNDISTORT_TOL and b_lo <= x <= b_hi:
        return x, True
    lo, hi = b_lo, b_hi
    x = min(max(x, lo), hi)
    for _ in range(MAX_ITER):
        f = ((((c5 * x + c4) * x + c3) * x + c2) * x + c1) * x + c0 - xd
        if f == 0.0:
            return x, True
        if f > 0.0:
            hi = x
        else:
            lo = x
        d = (((5.0 * c5 * x + 4.0 * c4) * x + 3.0 * c3) * x + 2.0 * c2) * x + c1
        xn = x - f / d
        if not (lo < xn < hi):                      # keep the bracket: bisect
            xn = 0.5 * (lo + hi)
        if abs(xn - x) <= UNDISTORT_TOL:
            return xn, True
        x = xn
    return x, False


@njit(cache=True)
def _invert_all(xd, on, c, b_lo, b_hi, identity, xd_lo, inv_h, K, M, tab, xd_mid, out):
    for i in range(xd.size):
        x, ok = invert_point(xd[i] if on[i] else xd_mid, c[0], c[1], c[2], c[3], c[4], c[5],
                             b_lo, b_hi, identity, xd_lo, inv_h, K, M, tab)
        out[i] = x if on[i] and ok else np.nan


def solve(coeffs, setup: InverseSetup, xd, on):
    """:func:`invert_point` over an array ``xd`` (any shape) where ``on``; NaN elsewhere."""
    xd = np.asarray(xd, dtype=float)
    flat = np.ascontiguousarray(xd).reshape(-1)
    mask = np.ascontiguousarray(np.broadcast_to(on, xd.shape)).reshape(-1)
    out = np.empty(flat.size)
    M = setup.table.shape[0] - 1
    _invert_all(readonly(flat), readonly(mask), readonly(np.asarray(coeffs, dtype=float)),
                setup.b_lo, setup.b_hi,
                float(setup.identity), setup.xd_lo, M / (setup.xd_hi - setup.xd_lo), setup.K,
                float(M), readonly(setup.table), 0.5 * (setup.xd_lo + setup.xd_hi), out)
    return out.reshape(xd.shape)


def invert(coeffs, xd, bounds=None) -> np.ndarray:
    """x̃ with p(x̃) = x̃' for an array ``xd`` (any shape), inside :func:`invertible_interval`.

    ``bounds`` ``(x_lo, x_hi)`` narrows that interval. NaN where ``xd`` is NaN or outside
    the image ``p(x_lo) … p(x_hi)``; converged to ``|Δx̃| <=`` :data:`UNDISTORT_TOL`.
    """
    c = check_coeffs(coeffs, 0)
    lo, hi = invertible_interval(c)
    if bounds is not None:
        lo, hi = max(lo, float(bounds[0])), min(hi, float(bounds[1]))
    setup = inverse_setup(tuple(float(v) for v in c), float(evaluate(c, lo)),
                          float(evaluate(c, hi)), 0)
    xd = np.asarray(xd, dtype=float)
    return solve(c, setup, xd, (xd >= setup.xd_lo) & (xd <= setup.xd_hi))


def undistort(cam, u_px, coeffs) -> np.ndarray:
    """Undistorted x̃ (shape of ``u_px``) of observed pixels u' (px) through lens ``coeffs`` (6,).

    ``cam`` (CameraParams) gives alpha, u0 and the sensor. x̃ solves ``p(x̃) = (u' − u0) /
    alpha`` (:func:`invert_point`), bit for bit the x̃ that :func:`calib.triangulate.
    triangulate` intersects; NaN where ``u'`` is NaN, off the sensor or outside
    :func:`usable_u_range`. DistortionNotInvertibleError if no pixel is invertible.
    """
    c = check_coeffs(coeffs, cam.id)
    u = np.asarray(u_px, dtype=float)
    setup = camera_setup(cam, c)
    u_lo, u_hi = u_limits(cam, setup)
    return solve(c, setup, (u - cam.u0_px) / cam.alpha_px, (u >= u_lo) & (u <= u_hi))
