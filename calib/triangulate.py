"""Triangulation of stereo pixel pairs in the common viewing plane (Eq. 16).

SYNOPSIS::

    from calib.model import TABLE1
    from calib.triangulate import triangulate
    X_w_mm, Y_w_mm = triangulate(*TABLE1, u1_px, u2_px)                  # raises on bad pairs
    X_w_mm, Y_w_mm, status = triangulate(*TABLE1, u1_px, u2_px, on_invalid="nan",
                                         return_status=True)

Each camera's lens is a polynomial from the undistorted normalised coordinate
x̃ = X_c / Z_c to the observed one x̃' = (u' − u0) / alpha::

    x̃' = c0 + c1 x̃ + c2 x̃² + c3 x̃³ + c4 x̃⁴ + c5 x̃⁵       coeffs = (c0, …, c5)

Eq. 7 is ``(0, 1, k0, k1, 0, k2)`` (:func:`lens_coeffs`); the Ma et al. (2014)
baseline uses a cubic ``(c0, c1, c2, c3, 0, 0)``. Once per call and camera the
lens is checked to be increasing over the whole sensor and its inverse is
tabulated there (512 intervals, cubic Hermite). Each pair then starts from the
table (within ~1e-11) and takes one Newton step; where that step δ does not
give a predicted error ``K δ²`` far below ``1e-12`` (``K = max|p''| / 2 min p'``)
the pair goes on with Newton safeguarded by bisection inside the sensor's
preimage, to ``|Δx̃| ≤ 1e-12``. The two lines ``X_ck − x̃_k Z_ck = 0`` (Eq. 2)
are then intersected. That is Eq. 16 with the undistorted
``u_k = alpha_k x̃_k + u0_k`` (Eq. 8); :func:`triangulate_reference` evaluates
Eq. 16 literally, in plain numpy, for the tests. ``benchmarks/bench_measure.py``
times it.

Invalid pairs get a :class:`Status` code; where several apply, the first in
this list wins:

``NONFINITE`` (1)
    ``u1`` or ``u2`` is NaN or ±inf.
``OFF_SENSOR`` (2)
    A pixel lies outside its camera's sensor ``[-0.5, width_px - 0.5]``
    (pixel convention: ``docs/conventions.md``).
``NOT_INVERTIBLE`` (6)
    A pixel is on the sensor but beyond its lens's usable range: past the
    point where the lens polynomial's slope falls below :data:`LENS_MIN_SLOPE`
    times its slope on the axis (at a fold, dx̃'/dx̃ = 0, the inverse does not
    exist; near one it amplifies pixel errors without bound). A lens fitted to
    points that cover only part of the sensor can fold between them and the
    sensor's edges; :func:`usable_u_range` gives the range that can be measured.
``NO_CONVERGENCE`` (5)
    The lens inversion did not converge (not expected: the iteration is
    bracketed; kept so that a failure can never be silent).
``PARALLEL`` (3)
    The two rays are parallel to within :data:`PARALLEL_SIN_TOL`: ``|sin|`` of
    the angle between them is below it, so the intersection is undetermined.
``BEHIND`` (4)
    The lines meet at ``Z_c <= 0`` for either camera: the rays themselves
    (half-lines in front of the cameras) do not meet.

With ``on_invalid="raise"`` any invalid pair raises :class:`MeasurementError`
naming the first bad index, its reason and the count; with ``"nan"`` those
entries are NaN. A lens whose slope on the axis ``c1`` is not positive raises
:class:`DistortionNotInvertibleError` before any pair is looked at.
"""

from __future__ import annotations

import math
import threading
from enum import IntEnum
from functools import lru_cache

import numpy as np
from numba import njit, prange
from scipy.optimize import brentq

from . import distortion
from .errors import DistortionNotInvertibleError, InputError, MeasurementError
from .model import CameraParams, H_from_params, camera_coords, rotation

#: Rays whose ``|sin(angle)|`` is below this are treated as parallel (Status.PARALLEL).
PARALLEL_SIN_TOL = 1e-6
#: Newton tolerance on x̃ (normalised units), as for :func:`calib.distortion.undistort`.
UNDISTORT_TOL = distortion.UNDISTORT_TOL
_MAX_ITER = 100
#: Intervals of the per-call table of the lens inverse that gives Newton its start.
_TABLE_INTERVALS = 512
#: Below this many pairs the single-threaded kernel is used (thread start-up dominates).
_PARALLEL_MIN = 20_000
_IDENTITY = (0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
#: |x̃| beyond which a lens is not considered (84° off axis): the inverse is sought inside.
_X_MAX = 10.0
#: Smallest usable lens slope dx̃'/dx̃, relative to its value c1 on the axis (Status.NOT_INVERTIBLE).
LENS_MIN_SLOPE = 1e-3


class Status(IntEnum):
    """Per-pair result codes of :func:`triangulate` (see the module docstring)."""

    OK = 0
    NONFINITE = 1
    OFF_SENSOR = 2
    PARALLEL = 3
    BEHIND = 4
    NO_CONVERGENCE = 5
    NOT_INVERTIBLE = 6


def lens_coeffs(cam: CameraParams) -> np.ndarray:
    """Lens polynomial coefficients ``(c0, …, c5)`` of Eq. 7: ``(0, 1, k0, k1, 0, k2)``."""
    return np.array([0.0, 1.0, cam.k0, cam.k1, 0.0, cam.k2])


def lens_eval(coeffs, x):
    """x̃' = Σ c_j x̃^j for an array ``x`` (any shape); ``coeffs`` shape (6,)."""
    return np.polynomial.polynomial.polyval(np.asarray(x, dtype=float), coeffs)


def project_lens(cam: CameraParams, coeffs, X_w, Y_w):
    """Observed u' of world points through the lens polynomial ``coeffs`` (Eq. 2, 8), px.

    ``alpha · p(X_c / Z_c) + u0``; NaN behind the camera (``Z_c <= 0``).
    """
    X_c, Z_c = camera_coords(cam, X_w, Y_w)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(Z_c > 0, X_c / Z_c, np.nan)
    return cam.alpha_px * lens_eval(coeffs, x) + cam.u0_px


def _lens_deriv(coeffs, x, order=1):
    c = np.polynomial.polynomial.polyder(np.asarray(coeffs, dtype=float), order)
    return np.polynomial.polynomial.polyval(np.asarray(x, dtype=float), c)


def lens_monotonic_interval(coeffs) -> tuple[float, float]:
    """Largest interval ``(x_lo, x_hi)`` around 0 on which the lens polynomial increases.

    The bounds are the real roots of dx̃'/dx̃ nearest 0 on each side (``±inf``
    where there is none); for Eq. 7 this is :func:`calib.distortion.monotonic_interval`.

    Raises
    ------
    DistortionNotInvertibleError
        If ``c1 = dx̃'/dx̃ (0) <= 0``.
    """
    c = np.asarray(coeffs, dtype=float)
    if c[1] <= 0.0:
        raise DistortionNotInvertibleError(
            f"lens polynomial has slope c1 = {c[1]:.6g} <= 0 at the optical axis")
    d = c[1:] * np.arange(1, 6)                    # derivative, ascending powers
    # drop top terms that are negligible for |x| <= _X_MAX (a 1e-300 coefficient would
    # make the companion matrix overflow); their roots lie far beyond any field of view
    size = np.abs(d) * float(_X_MAX) ** np.arange(5)
    top = int(np.flatnonzero(size > 1e-30 * size.max())[-1])
    roots = np.polynomial.polynomial.polyroots(d[:top + 1]) if top > 0 else np.array([])
    # a near-real complex pair means the slope nearly vanishes: treat as a bound
    real = roots[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots.real))].real
    pos, neg = real[real > 0], real[real < 0]
    return (float(neg.max()) if neg.size else -math.inf,
            float(pos.min()) if pos.size else math.inf)


def _preimage(c, xd, m_lo, m_hi):
    """x in the increasing stretch (m_lo, m_hi) (bounds may be ±inf or huge) with p(x) = xd."""
    f = lambda x: float(lens_eval(c, x)) - xd  # noqa: E731
    a, b = max(-1.0, m_lo), min(1.0, m_hi)
    while f(a) > 0:             # p(m_lo) < xd (checked) and p → −inf where unbounded
        a = max(2.0 * a, m_lo)
    while f(b) < 0:
        b = min(2.0 * b, m_hi)
    return brentq(f, a, b, xtol=1e-16, maxiter=200)


def _bisect(c, xd, lo, hi):
    """Vectorised bisection + Newton polish of p(x) = xd on the increasing [lo, hi]."""
    lo, hi = np.full(xd.shape, lo), np.full(xd.shape, hi)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        above = lens_eval(c, mid) > xd
        hi, lo = np.where(above, mid, hi), np.where(above, lo, mid)
    x = 0.5 * (lo + hi)
    return x - (lens_eval(c, x) - xd) / _lens_deriv(c, x)


@lru_cache(maxsize=64)
def _lens_setup(coeffs: tuple, xd_lo: float, xd_hi: float, cam_id: int) -> tuple:
    """Per-call lens constants; checks invertibility over the sensor ``[xd_lo, xd_hi]``.

    Returns ``(identity, b_lo, b_hi, K, table, xd_lo, xd_hi)``: the Newton
    bracket (preimage of the usable part of the sensor, slightly widened),
    ``K = max|p''| / (2 min p')`` over it (Newton's error after a step δ is
    about K δ²), the table ``[x̃_j, h / p'(x̃_j)]`` of the inverse at
    x̃'_j = xd_lo + j h, shape (M + 1, 2), and the usable range ``[xd_lo, xd_hi]``
    of x̃' (the sensor's, cut at a fold: :func:`usable_u_range`).
    """
    c = np.array(coeffs)
    if coeffs == _IDENTITY:
        return True, xd_lo, xd_hi, 0.0, np.zeros((2, 2)), xd_lo, xd_hi
    m_lo, m_hi = _usable_interval(c)
    img_lo = float(lens_eval(c, m_lo))
    img_hi = float(lens_eval(c, m_hi))
    # pixels beyond a fold (or where the slope is too small) are NOT_INVERTIBLE, not an error
    xd_lo, xd_hi = max(xd_lo, img_lo), min(xd_hi, img_hi)
    if not xd_lo < xd_hi:
        raise DistortionNotInvertibleError(
            f"camera {cam_id}: lens polynomial {tuple(float(v) for v in c)} is not invertible "
            f"anywhere on the sensor (usable range x' in [{img_lo:.4g}, {img_hi:.4g}])")
    b_lo = _preimage(c, xd_lo, m_lo, m_hi)
    b_hi = _preimage(c, xd_hi, m_lo, m_hi)
    # widen slightly (staying inside the increasing stretch) so edge pixels are interior
    w = 1e-9 * (b_hi - b_lo) + 1e-12
    b_lo = max(b_lo - w, 0.5 * (b_lo + m_lo)) if math.isfinite(m_lo) else b_lo - w
    b_hi = min(b_hi + w, 0.5 * (b_hi + m_hi)) if math.isfinite(m_hi) else b_hi + w
    xs = np.linspace(b_lo, b_hi, 4097)
    K = 2.0 * np.abs(_lens_deriv(c, xs, 2)).max() / (2.0 * _lens_deriv(c, xs).min())
    M = _TABLE_INTERVALS
    h = (xd_hi - xd_lo) / M
    xt = _bisect(c, xd_lo + h * np.arange(M + 1), b_lo, b_hi)
    table = np.stack([xt, h / _lens_deriv(c, xt)], axis=1)
    return False, b_lo, b_hi, float(K), table, xd_lo, xd_hi


def _usable_interval(c) -> tuple[float, float]:
    """Interval around 0 where the lens slope is >= LENS_MIN_SLOPE · c1 (|x̃| <= _X_MAX)."""
    m_lo, m_hi = lens_monotonic_interval(c)
    m_lo, m_hi = max(m_lo, -_X_MAX), min(m_hi, _X_MAX)
    thr = LENS_MIN_SLOPE * c[1]
    out = []
    for end in (m_lo, m_hi):
        xs = np.linspace(0.0, end, 4097)
        below = np.flatnonzero(_lens_deriv(c, xs) < thr)
        if below.size == 0:
            out.append(end)
            continue
        j = int(below[0])
        f = lambda x: float(_lens_deriv(c, x)) - thr  # noqa: E731
        out.append(brentq(f, xs[j - 1], xs[j], xtol=1e-15))
    return out[0], out[1]


def usable_u_range(cam: CameraParams, coeffs=None) -> tuple[float, float]:
    """Pixel range ``(u_lo_px, u_hi_px)`` of the sensor that the lens can invert.

    The whole sensor ``(-0.5, width_px - 0.5)`` for a lens that is increasing
    over it with a slope of at least :data:`LENS_MIN_SLOPE` · c1; narrower where
    it folds. Pixels outside it triangulate to ``Status.NOT_INVERTIBLE``.
    """
    c = lens_coeffs(cam) if coeffs is None else np.asarray(coeffs, dtype=float)
    setup = _lens_setup(tuple(float(v) for v in c), *cam.xd_range(), cam.id)
    return _u_limits(cam, setup)


def _u_limits(cam, setup) -> tuple[float, float]:
    """Usable pixel limits from a ``_lens_setup`` result (exact sensor edges where uncut)."""
    xd_lo, xd_hi = cam.xd_range()
    e_lo, e_hi = setup[-2], setup[-1]
    u_lo = -0.5 if e_lo <= xd_lo else cam.u0_px + cam.alpha_px * e_lo
    u_hi = cam.width_px - 0.5 if e_hi >= xd_hi else cam.u0_px + cam.alpha_px * e_hi
    return u_lo, u_hi


def undistort_normalised(cam: CameraParams, u_px, coeffs=None) -> np.ndarray:
    """Undistorted x̃ of observed pixels through a general lens polynomial (plain numpy).

    Parameters
    ----------
    cam : CameraParams
        Gives alpha, u0 and the sensor width.
    u_px : array-like, shape (...)
        Observed pixels u', px.
    coeffs : array-like, shape (6,), optional
        Lens polynomial (module docstring); default :func:`lens_coeffs` (Eq. 7).

    Returns
    -------
    ndarray, shape (...)
        x̃ with ``p(x̃) = (u' − u0) / alpha``; NaN where ``u'`` is NaN, off the sensor
        or outside :func:`usable_u_range`.

    Raises
    ------
    DistortionNotInvertibleError
        If the polynomial is not increasing over the sensor.
    """
    c = lens_coeffs(cam) if coeffs is None else np.asarray(coeffs, dtype=float)
    if c.shape != (6,) or not np.all(np.isfinite(c)):
        raise InputError(f"camera {cam.id}: lens coeffs must be 6 finite numbers, got {coeffs!r}")
    u = np.asarray(u_px, dtype=float)
    xd_lo, xd_hi = cam.xd_range()
    setup = _lens_setup(tuple(float(v) for v in c), xd_lo, xd_hi, cam.id)
    ident, lo, hi = setup[:3]
    u_lo, u_hi = _u_limits(cam, setup)
    on = (u >= u_lo) & (u <= u_hi)
    xd = np.where(on, (u - cam.u0_px) / cam.alpha_px, 0.5 * (xd_lo + xd_hi))
    x = xd if ident else _bisect(c, xd, lo, hi)
    return np.where(on, x, np.nan)


def _camera_pack(cam: CameraParams, coeffs) -> tuple[tuple, np.ndarray]:
    """Constants of one camera for the kernel: (24 floats, inverse table (M + 1, 2))."""
    if not isinstance(cam, CameraParams):
        raise InputError(f"cameras must be CameraParams, got {type(cam).__name__}")
    c = lens_coeffs(cam) if coeffs is None else np.asarray(coeffs, dtype=float)
    if c.shape != (6,) or not np.all(np.isfinite(c)):
        raise InputError(f"camera {cam.id}: lens coeffs must be 6 finite numbers, got {coeffs!r}")
    setup = _lens_setup(tuple(float(v) for v in c), *cam.xd_range(), cam.id)
    ident, b_lo, b_hi, K, table, xd_lo, xd_hi = setup
    u_lo, u_hi = _u_limits(cam, setup)
    A = rotation(cam)
    M = table.shape[0] - 1
    geo = (cam.alpha_px, cam.u0_px, u_lo, u_hi, *(float(v) for v in c), b_lo, b_hi,
           A[0, 0], A[0, 1], A[1, 0], A[1, 1], cam.tx_mm, cam.tz_mm, float(ident),
           xd_lo, M / (xd_hi - xd_lo), K, 0.5 * (xd_lo + xd_hi), float(M))
    return tuple(float(v) for v in geo), table


@njit(cache=True)
def _newton_safeguarded(xd, x, g):
    """Bracketed Newton (bisection fallback) for p(x̃) = xd from x; (x̃, converged)."""
    c0, c1, c2, c3, c4, c5 = g[4], g[5], g[6], g[7], g[8], g[9]
    lo, hi = g[10], g[11]
    x = min(max(x, lo), hi)
    for _ in range(_MAX_ITER):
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


@njit(cache=True, inline="always")
def _invert(xd, g, tab):
    """x̃ with p(x̃) = xd: cubic Hermite start from the table, one Newton step; (x̃, ok)."""
    if g[18] != 0.0:
        return xd, True
    t = (xd - g[19]) * g[20]
    j = min(max(int(t), 0), int(g[23]) - 1)
    t -= j
    s = 1.0 - t
    x = ((1.0 + 2.0 * t) * tab[j, 0] + t * tab[j, 1]) * s * s \
        + ((3.0 - 2.0 * t) * tab[j + 1, 0] - s * tab[j + 1, 1]) * t * t
    c0, c1, c2, c3, c4, c5 = g[4], g[5], g[6], g[7], g[8], g[9]
    f = ((((c5 * x + c4) * x + c3) * x + c2) * x + c1) * x + c0 - xd
    d = (((5.0 * c5 * x + 4.0 * c4) * x + 3.0 * c3) * x + 2.0 * c2) * x + c1
    step = f / d
    x -= step
    # error after the step ≈ K step²; accept far below the tolerance, else iterate
    if g[21] * step * step <= 1e-3 * UNDISTORT_TOL and g[10] <= x <= g[11]:
        return x, True
    return _newton_safeguarded(xd, x, g)


@njit(cache=True, inline="always")
def _pair(i, u1, u2, g1, t1, g2, t2, X, Y, st):
    """Triangulate pair i into X[i], Y[i], st[i]; returns 1 if invalid (codes: module doc)."""
    a, b = u1[i], u2[i]
    fin = np.isfinite(a) & np.isfinite(b)
    on = (a >= g1[2]) & (a <= g1[3]) & (b >= g2[2]) & (b <= g2[3])
    xd1 = (a - g1[1]) / g1[0] if on else g1[22]      # a safe value where off or NaN
    xd2 = (b - g2[1]) / g2[0] if on else g2[22]
    x1, ok1 = _invert(xd1, g1, t1)
    x2, ok2 = _invert(xd2, g2, t2)
    # line k: (a00 − x a10) X + (a01 − x a11) Y = x tz − tx, i.e. X_c − x Z_c = 0 (Eq. 2)
    p1, s1, r1 = g1[12] - x1 * g1[14], g1[13] - x1 * g1[15], x1 * g1[17] - g1[16]
    p2, s2, r2 = g2[12] - x2 * g2[14], g2[13] - x2 * g2[15], x2 * g2[17] - g2[16]
    det = p1 * s2 - s1 * p2                        # = |n1||n2| sin(angle), |n_k| = √(1+x_k²)
    inv = 1.0 / det
    Xw = (r1 * s2 - s1 * r2) * inv
    Yw = (p1 * r2 - r1 * p2) * inv
    par = det * det < PARALLEL_SIN_TOL**2 * ((1.0 + x1 * x1) * (1.0 + x2 * x2))
    behind = (g1[14] * Xw + g1[15] * Yw + g1[17] <= 0.0) | (g2[14] * Xw + g2[15] * Yw
                                                             + g2[17] <= 0.0)
    s = 4 if behind else 0                         # lowest priority first
    s = 3 if par else s
    s = s if ok1 & ok2 else 5
    s = s if on else 2
    s = s if fin else 1
    X[i] = Xw if s == 0 else np.nan
    Y[i] = Yw if s == 0 else np.nan
    st[i] = s
    return 1 if s != 0 else 0


@njit(cache=True, parallel=True)
def _kernel_parallel(u1, u2, g1, t1, g2, t2, X, Y, st):
    bad = 0
    for i in prange(u1.size):
        bad += _pair(i, u1, u2, g1, t1, g2, t2, X, Y, st)
    return bad


@njit(cache=True, error_model="numpy")
def _kernel_serial(u1, u2, g1, t1, g2, t2, X, Y, st):
    bad = 0
    for i in range(u1.size):
        bad += _pair(i, u1, u2, g1, t1, g2, t2, X, Y, st)
    return bad


def _as_pairs(u1_px, u2_px):
    try:
        u1 = np.asarray(u1_px, dtype=np.float64)
        u2 = np.asarray(u2_px, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("pixel coordinates u1, u2 must be numeric") from None
    try:
        shape = np.broadcast_shapes(u1.shape, u2.shape)
    except ValueError:
        raise InputError(f"u1 and u2 have incompatible shapes {u1.shape} and {u2.shape}") from None
    if u1.shape != shape or u2.shape != shape:
        u1, u2 = np.broadcast_to(u1, shape), np.broadcast_to(u2, shape)
    return np.ascontiguousarray(u1).reshape(-1), np.ascontiguousarray(u2).reshape(-1), shape


def _describe(i, code, u1, u2, cams):
    """One-line reason for pair ``i`` with status ``code``."""
    if code == Status.NONFINITE:
        return f"u1 = {u1[i]}, u2 = {u2[i]} is not finite"
    if code == Status.OFF_SENSOR:
        k, u = (1, u1[i]) if not -0.5 <= u1[i] <= cams[0].width_px - 0.5 else (2, u2[i])
        return (f"u{k} = {u} px is off camera {cams[k - 1].id}'s sensor "
                f"[-0.5, {cams[k - 1].width_px - 0.5}]")
    if code == Status.NOT_INVERTIBLE:
        return (f"u1 = {u1[i]} px or u2 = {u2[i]} px lies beyond its lens's usable range "
                "(the fitted distortion folds or flattens there; see usable_u_range)")
    if code == Status.PARALLEL:
        return f"the two rays are parallel (|sin angle| < {PARALLEL_SIN_TOL:g})"
    if code == Status.BEHIND:
        return "the two rays meet behind a camera (Z_c <= 0)"
    return "the lens inversion did not converge"


def _finish(X, Y, st, bad, shape, on_invalid, return_status, u1, u2, cams):
    off = np.flatnonzero(st == Status.OFF_SENSOR)
    if off.size:    # the kernel checks the usable range: tell the two reasons apart
        a, b = u1[off], u2[off]
        on = ((a >= -0.5) & (a <= cams[0].width_px - 0.5)
              & (b >= -0.5) & (b <= cams[1].width_px - 0.5))
        st[off[on]] = Status.NOT_INVERTIBLE
    if bad and on_invalid == "raise":
        i = int(np.flatnonzero(st)[0])
        where = i if len(shape) <= 1 else tuple(int(j) for j in np.unravel_index(i, shape))
        raise MeasurementError(
            f"pair {where}: {_describe(i, int(st[i]), u1, u2, cams)} "
            f"({bad} of {st.size} pairs invalid; on_invalid='nan' gives NaN there)", index=where)
    out = (X.reshape(shape), Y.reshape(shape))
    return out + (st.reshape(shape),) if return_status else out


def _check_mode(on_invalid):
    if on_invalid not in ("raise", "nan"):
        raise InputError(f"on_invalid must be 'raise' or 'nan', got {on_invalid!r}")


def triangulate(cam1, cam2, u1_px, u2_px, coeffs1=None, coeffs2=None, on_invalid="raise",
                return_status=False):
    """World coordinates of observed pixel pairs (Eq. 7, 8, 16); fused numba kernel.

    Parameters
    ----------
    cam1, cam2 : CameraParams
        The two cameras (only alpha, u0, theta, tx, tz and width are used when
        ``coeffs`` are given).
    u1_px, u2_px : array-like, broadcastable shapes (...)
        Observed (distorted) pixel coordinates u' of the same point in cameras 1
        and 2, px.
    coeffs1, coeffs2 : array-like, shape (6,), optional
        Lens polynomials ``(c0, …, c5)`` (module docstring); default
        :func:`lens_coeffs` of each camera (Eq. 7).
    on_invalid : {"raise", "nan"}
        What an invalid pair does (module docstring).
    return_status : bool
        Also return the per-pair :class:`Status` codes.

    Returns
    -------
    X_w_mm, Y_w_mm : ndarray, broadcast shape of the inputs
        Intersection of the two rays in the viewing plane, mm; NaN at invalid
        pairs (``on_invalid="nan"``).
    status : ndarray of int8, same shape
        Only with ``return_status=True``.

    Raises
    ------
    MeasurementError
        ``on_invalid="raise"`` and some pair is invalid.
    DistortionNotInvertibleError
        A lens polynomial has no usable range on its camera's sensor (``c1 <= 0``).
    InputError
        Non-numeric or non-broadcastable input, bad ``coeffs`` or ``on_invalid``.
    """
    _check_mode(on_invalid)
    g1, q1 = _camera_pack(cam1, coeffs1)
    g2, q2 = _camera_pack(cam2, coeffs2)
    u1, u2, shape = _as_pairs(u1_px, u2_px)
    n = u1.size
    X, Y, st = np.empty(n), np.empty(n), np.empty(n, dtype=np.int8)
    # the parallel kernel only from the main thread: callers may run us in worker threads
    par = n >= _PARALLEL_MIN and threading.current_thread() is threading.main_thread()
    kernel = _kernel_parallel if par else _kernel_serial
    bad = int(kernel(u1, u2, g1, q1, g2, q2, X, Y, st))
    return _finish(X, Y, st, bad, shape, on_invalid, return_status, u1, u2, (cam1, cam2))


def _undistort_reference(cam, coeffs, xd):
    """Plain-numpy lens inverse: calib.distortion for Eq. 7, else bisection + Newton polish."""
    c = lens_coeffs(cam) if coeffs is None else np.asarray(coeffs, dtype=float)
    _, lo, hi, *_ = _lens_setup(tuple(float(v) for v in c), *cam.xd_range(), cam.id)
    if c[0] == 0.0 and c[1] == 1.0 and c[4] == 0.0:
        # bracket: the usable range's preimage (undistort's own bounds can be ~1e15 wide)
        return distortion.undistort(xd, (c[2], c[3], c[5]), bounds=(lo, hi))
    return _bisect(c, xd, lo, hi)


def triangulate_reference(cam1, cam2, u1_px, u2_px, coeffs1=None, coeffs2=None,
                          on_invalid="raise", return_status=False):
    """Plain-numpy :func:`triangulate`, evaluating Eq. 16 literally; for tests.

    Same arguments, results and invalid-pair rules as :func:`triangulate`. The
    undistorted pixels ``u_k = alpha_k x̃_k + u0_k`` (Eq. 8) go into Eq. 16 with
    H of Eq. 3 from :func:`calib.model.H_from_params` (scaled so ``h23 = tz``).
    """
    _check_mode(on_invalid)
    cams = (cam1, cam2)
    for cam, c in zip(cams, (coeffs1, coeffs2)):
        _camera_pack(cam, c)                         # same input checks
    u1, u2, shape = _as_pairs(u1_px, u2_px)
    st = np.zeros(u1.size, dtype=np.int8)
    fin = np.isfinite(u1) & np.isfinite(u2)
    st[~fin] = Status.NONFINITE
    on = np.ones(u1.size, dtype=bool)
    usable = np.ones(u1.size, dtype=bool)
    for cam, c, u in zip(cams, (coeffs1, coeffs2), (u1, u2)):
        on &= (u >= -0.5) & (u <= cam.width_px - 0.5)
        u_lo, u_hi = usable_u_range(cam, c)
        usable &= (u >= u_lo) & (u <= u_hi)
    st[fin & ~on] = Status.OFF_SENSOR
    st[fin & on & ~usable] = Status.NOT_INVERTIBLE
    ok = st == Status.OK
    x = []
    for cam, c, u in zip(cams, (coeffs1, coeffs2), (u1, u2)):
        xk = np.full(u.size, np.nan)
        xk[ok] = _undistort_reference(cam, c, (u[ok] - cam.u0_px) / cam.alpha_px)
        x.append(xk)
    ua, ub = (cam.alpha_px * xk + cam.u0_px for cam, xk in zip(cams, x))   # Eq. 8
    h, hh = H_from_params(cam1), H_from_params(cam2)
    den = ((ua * h[3] - h[0]) * (ub * hh[4] - hh[1])
           - (ua * h[4] - h[1]) * (ub * hh[3] - hh[0]))
    b1, b2 = h[2] - ua * h[5], hh[2] - ub * hh[5]
    with np.errstate(divide="ignore", invalid="ignore"):                   # Eq. 16
        X = ((ub * hh[4] - hh[1]) * b1 + (-ua * h[4] + h[1]) * b2) / den
        Y = ((-ub * hh[3] + hh[0]) * b1 + (ua * h[3] - h[0]) * b2) / den
    # |h_k row 1 − u h_k row 2| = alpha_k √(1 + x_k²) because h21² + h22² = 1
    sin = np.abs(den) / (cam1.alpha_px * cam2.alpha_px
                         * np.sqrt((1 + x[0] ** 2) * (1 + x[1] ** 2)))
    st[ok & (sin < PARALLEL_SIN_TOL)] = Status.PARALLEL
    ok = st == Status.OK
    Zc1, Zc2 = h[3] * X + h[4] * Y + h[5], hh[3] * X + hh[4] * Y + hh[5]
    st[ok & ((Zc1 <= 0) | (Zc2 <= 0))] = Status.BEHIND
    X[st != 0] = np.nan
    Y[st != 0] = np.nan
    bad = int(np.count_nonzero(st))
    return _finish(X, Y, st, bad, shape, on_invalid, return_status, u1, u2, cams)
