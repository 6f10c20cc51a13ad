"""Triangulation of stereo pixel pairs in the common viewing plane (Eq. 16).

SYNOPSIS::

    from calib.model import TABLE1
    from calib.triangulate import triangulate
    X_w_mm, Y_w_mm = triangulate(*TABLE1, u1_px, u2_px)                  # raises on bad pairs
    X_w_mm, Y_w_mm, status = triangulate(*TABLE1, u1_px, u2_px, on_invalid="nan",
                                         return_status=True)

Each camera's lens is a polynomial x̃ → x̃' (:mod:`calib.lens`; Eq. 7 by
default, the Ma et al. (2014) cubic for that baseline). Once per call and
camera the lens's invertible range on the sensor is found and its inverse is
tabulated there (:func:`calib.lens.inverse_setup`: 512 intervals, cubic
Hermite); each pixel is then inverted by the one inversion,
:func:`calib.lens.invert_point` (table start, one Newton step, safeguarded
Newton where that step's predicted error is not far below ``1e-12``).
The two lines ``X_ck − x̃_k Z_ck = 0`` (Eq. 2) are then intersected. That is
Eq. 16 with the undistorted ``u_k = alpha_k x̃_k + u0_k`` (Eq. 8); the tests
check it against Eq. 16 evaluated literally in plain numpy.
``benchmarks/bench_measure.py`` times it.

Invalid pairs get a :class:`Status` code; where several apply, the first in
this list wins:

``NONFINITE`` (1)
    ``u1`` or ``u2`` is NaN or ±inf.
``OFF_SENSOR`` (2)
    A pixel lies outside its camera's sensor ``[-0.5, width_px - 0.5]``
    (pixel convention: ``docs/conventions.md``).
``NOT_INVERTIBLE`` (6)
    A pixel is on the sensor but beyond its lens's usable range
    (:data:`calib.lens.MIN_SLOPE`). A lens fitted to points that cover only part
    of the sensor can fold between them and the sensor's edges;
    :func:`calib.lens.usable_u_range` gives the range that can be measured.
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

import threading
from enum import IntEnum

import numpy as np
from numba import njit, prange

from . import lens
from .errors import InputError, MeasurementError
from .lens import invert_point
from .model import CameraParams, R_cam_world
from .numba_cache import readonly

#: Rays whose ``|sin(angle)|`` is below this are treated as parallel (Status.PARALLEL).
PARALLEL_SIN_TOL = 1e-6
#: Newton tolerance on x̃ (normalised units) of the inversion (:data:`calib.lens.UNDISTORT_TOL`).
UNDISTORT_TOL = lens.UNDISTORT_TOL
#: Iterations of the safeguarded Newton before Status.NO_CONVERGENCE (:data:`calib.lens.MAX_ITER`).
MAX_ITER = lens.MAX_ITER
#: Below this many pairs the single-threaded kernel is used (thread start-up dominates).
PARALLEL_MIN = 20_000

# Layout of the 24 floats ``g`` the kernel reads per camera (built by camera_pack):
G_ALPHA, G_U0 = 0, 1          # alpha_px, u0_px
G_U_LO, G_U_HI = 2, 3         # usable pixel range (lens.u_limits)
G_C = 4                       # lens coefficients c0 … c5 at G_C … G_C + 5
G_B_LO, G_B_HI = 10, 11       # Newton bracket in x̃ (InverseSetup.b_lo, b_hi)
G_A = 12                      # rotation A of Eq. 2, row-major, at G_A … G_A + 3
G_TX, G_TZ = 16, 17           # translation of Eq. 2, mm
G_IDENTITY = 18               # 1.0 for the identity lens (no inversion)
G_XD_LO, G_INV_H = 19, 20     # table origin in x̃' and 1 / its step
G_K = 21                      # Newton constant K (InverseSetup.K)
G_XD_MID = 22                 # a safe x̃' (middle of the range) for off or NaN pixels
G_M = 23                      # number of table intervals M
G_SIZE = 24


class Status(IntEnum):
    """Per-pair result codes of :func:`triangulate` (see the module docstring)."""

    OK = 0
    NONFINITE = 1
    OFF_SENSOR = 2
    PARALLEL = 3
    BEHIND = 4
    NO_CONVERGENCE = 5
    NOT_INVERTIBLE = 6


def camera_pack(cam: CameraParams, lens_coeffs) -> tuple[tuple, np.ndarray]:
    """Constants of one camera for the kernel: (``G_SIZE`` floats, inverse table (M + 1, 2)).

    ``lens_coeffs``: lens polynomial, shape (6,), or None for Eq. 7 of ``cam``.
    """
    if not isinstance(cam, CameraParams):
        raise InputError(f"cameras must be CameraParams, got {type(cam).__name__}")
    c = lens.eq7_coeffs(cam.k) if lens_coeffs is None else lens.check_coeffs(lens_coeffs, cam.id)
    s = lens.camera_setup(cam, c)
    u_lo, u_hi = lens.u_limits(cam, s)
    A = R_cam_world(cam)
    M = s.table.shape[0] - 1
    geo = (cam.alpha_px, cam.u0_px, u_lo, u_hi, *(float(v) for v in c), s.b_lo, s.b_hi,
           A[0, 0], A[0, 1], A[1, 0], A[1, 1], cam.tx_mm, cam.tz_mm, float(s.identity),
           s.xd_lo, M / (s.xd_hi - s.xd_lo), s.K, 0.5 * (s.xd_lo + s.xd_hi), float(M))
    return tuple(float(v) for v in geo), s.table


@njit(cache=True, inline="always")
def _invert(xd, g, tab):
    """x̃ with p(x̃) = xd: the one inversion, :func:`calib.lens.invert_point`; (x̃, ok)."""
    return invert_point(xd, g[G_C], g[G_C + 1], g[G_C + 2], g[G_C + 3], g[G_C + 4], g[G_C + 5],
                        g[G_B_LO], g[G_B_HI], g[G_IDENTITY], g[G_XD_LO], g[G_INV_H], g[G_K],
                        g[G_M], tab)


@njit(cache=True, inline="always")
def _pair(i, u1, u2, g1, t1, g2, t2, X, Y, st):
    """Triangulate pair i into X[i], Y[i], st[i]; returns 1 if invalid (codes: module doc)."""
    a, b = u1[i], u2[i]
    fin = np.isfinite(a) & np.isfinite(b)
    on = (a >= g1[G_U_LO]) & (a <= g1[G_U_HI]) & (b >= g2[G_U_LO]) & (b <= g2[G_U_HI])
    xd1 = (a - g1[G_U0]) / g1[G_ALPHA] if on else g1[G_XD_MID]      # a safe value where off or NaN
    xd2 = (b - g2[G_U0]) / g2[G_ALPHA] if on else g2[G_XD_MID]
    x1, ok1 = _invert(xd1, g1, t1)
    x2, ok2 = _invert(xd2, g2, t2)
    # line k: (a00 − x a10) X + (a01 − x a11) Y = x tz − tx, i.e. X_c − x Z_c = 0 (Eq. 2)
    p1, s1 = g1[G_A] - x1 * g1[G_A + 2], g1[G_A + 1] - x1 * g1[G_A + 3]
    r1 = x1 * g1[G_TZ] - g1[G_TX]
    p2, s2 = g2[G_A] - x2 * g2[G_A + 2], g2[G_A + 1] - x2 * g2[G_A + 3]
    r2 = x2 * g2[G_TZ] - g2[G_TX]
    det = p1 * s2 - s1 * p2                        # = |n1||n2| sin(angle), |n_k| = √(1+x_k²)
    inv = 1.0 / det
    Xw = (r1 * s2 - s1 * r2) * inv
    Yw = (p1 * r2 - r1 * p2) * inv
    par = det * det < PARALLEL_SIN_TOL**2 * ((1.0 + x1 * x1) * (1.0 + x2 * x2))
    behind = ((g1[G_A + 2] * Xw + g1[G_A + 3] * Yw + g1[G_TZ] <= 0.0)
              | (g2[G_A + 2] * Xw + g2[G_A + 3] * Yw + g2[G_TZ] <= 0.0))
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


def pair_arrays(u1_px, u2_px):
    """``u1, u2`` as flat float64 arrays of their broadcast shape; returns (u1, u2, shape)."""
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
                "(the fitted distortion folds or flattens there; see calib.lens.usable_u_range)")
    if code == Status.PARALLEL:
        return f"the two rays are parallel (|sin angle| < {PARALLEL_SIN_TOL:g})"
    if code == Status.BEHIND:
        return "the two rays meet behind a camera (Z_c <= 0)"
    return "the lens inversion did not converge"


def finish_pairs(X, Y, st, shape, on_invalid, return_status, u1, u2, cams):
    """Tell off-sensor from not-invertible pixels, then raise or return (module docstring)."""
    bad = int(np.count_nonzero(st))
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


def check_on_invalid(on_invalid):
    if on_invalid not in ("raise", "nan"):
        raise InputError(f"on_invalid must be 'raise' or 'nan', got {on_invalid!r}")


def triangulate(cam1, cam2, u1_px, u2_px, lens_coeffs1=None, lens_coeffs2=None, on_invalid="raise",
                return_status=False):
    """World coordinates of observed pixel pairs (Eq. 7, 8, 16); fused numba kernel.

    Parameters
    ----------
    cam1, cam2 : CameraParams
        The two cameras (only alpha, u0, theta, tx, tz and width are used when
        ``lens_coeffs`` are given).
    u1_px, u2_px : array-like, broadcastable shapes (...)
        Observed (distorted) pixel coordinates u' of the same point in cameras 1
        and 2, px.
    lens_coeffs1, lens_coeffs2 : array-like, shape (6,), optional
        Lens polynomials ``(c0, …, c5)`` (module docstring); default
        Eq. 7 of each camera (:func:`calib.lens.eq7_coeffs`).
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
        Non-numeric or non-broadcastable input, bad ``lens_coeffs`` or ``on_invalid``.
    """
    check_on_invalid(on_invalid)
    g1, q1 = camera_pack(cam1, lens_coeffs1)
    g2, q2 = camera_pack(cam2, lens_coeffs2)
    u1, u2, shape = pair_arrays(u1_px, u2_px)
    n = u1.size
    X, Y, st = np.empty(n), np.empty(n), np.empty(n, dtype=np.int8)
    # the parallel kernel only from the main thread: callers may run us in worker threads
    par = n >= PARALLEL_MIN and threading.current_thread() is threading.main_thread()
    kernel = _kernel_parallel if par else _kernel_serial
    # read-only inputs: one compiled specialisation (calib.numba_cache.readonly)
    kernel(readonly(u1), readonly(u2), g1, readonly(q1), g2, readonly(q2), X, Y, st)
    return finish_pairs(X, Y, st, shape, on_invalid, return_status, u1, u2, (cam1, cam2))
