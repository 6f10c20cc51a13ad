"""Non-linear refinement: per camera (Eq. 14) and joint stereo (Eq. 15).

SYNOPSIS::

    from calib.refine import refine_camera, refine_stereo
    fit1 = refine_camera(cam1_init, X1, Y1, u1)       # LM over 8 parameters, from k = 0
    fit2 = refine_camera(cam2_init, X2, Y2, u2)
    joint = refine_stereo(fit1.camera, fit2.camera, (X1, Y1, u1), (X2, Y2, u2))
    joint.cameras, joint.rms_px, joint.phi_rad, joint.T_mm

Both fits are Levenberg–Marquardt (:mod:`calib.lm`: ``least_squares(method="lm")``'s
MINPACK call, bit for bit) with the analytic
Jacobian of the one projection, :func:`calib.projection.eq7_point`, looped by
the numba kernels :func:`calib.projection.residuals_eq7` and
:func:`calib.projection.jacobian_eq7` on plain vectors (no ``CameraParams`` per
evaluation) because this is the hot path (``benchmarks/bench_calibrate.py``).
Parameters are scaled by ``x_scale`` since they span seven orders of
magnitude (α ≈ 1400 px, k ≈ 0.1). Why Eq. 15 changes nothing when the
viewing planes are coplanar, and the optional baseline constraint that does:
``docs/method.md``. Parameter order and frames: ``docs/conventions.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConvergenceError, InputError
from .frozen import readonly
from .lm import least_squares_lm
from .model import N_PARAMS, CameraParams, camera_coords
from .numba_cache import readonly as readonly_view
from .parametrisation import Parametrisation, joint_reduced, parse
from .projection import jacobian_eq7, residuals_eq7

#: Typical size of each parameter (PARAM_NAMES order), the solver's ``x_scale``.
X_SCALE = np.array([100.0, 10.0, 0.01, 10.0, 10.0, 0.01, 0.01, 0.01])
#: Evaluation budget of each LM fit. A fold of 3 translations of the planned layout (rows
#: between Y_w -377 and -95 mm only) needs ~2200 along the flat direction; 1000 stopped it.
MAX_NFEV = 5000
#: Stopping tolerances of both fits: 1e-15, so that LM does not stop short along the flat
#: u0–θ–tx–k0 direction (docs/method.md, "Pipeline" and "Conditioning").
LM_TOL = dict(ftol=1e-15, xtol=1e-15, gtol=1e-15)


def _kernel_inputs(*arrays):
    # the kernels' inputs as contiguous float64 read-only views, whoever owns them (a pandas
    # column, a frozen fit): one compiled specialisation each (calib.numba_cache.readonly);
    # made once per fit, not per evaluation
    return tuple(readonly_view(np.ascontiguousarray(a, dtype=float)) for a in arrays)


def _residual(p, g, X, Y, u, r):
    # X, Y, u from _kernel_inputs; p, LM's new point, as a read-only view
    residuals_eq7(readonly_view(p), g, X, Y, u, r)


def _jacobian(p, g, X, Y, J):
    jacobian_eq7(readonly_view(p), g, X, Y, J)


def _lm(fun, jac, q0, x_scale, max_nfev):
    """LM with MINPACK's stray read guarded (:mod:`calib.lm`); ``jac`` returns the zero
    guard column itself, shape ``(n_residuals, q0.size + 1)``."""
    return least_squares_lm(fun, q0, jac, x_scale=x_scale, guard_in_jac=True,
                            max_nfev=max_nfev, **LM_TOL)


def residual_jacobian(p, g, X, Y, u, want_jac=True):
    """Residuals ``project(p; X, Y) − u`` (Eq. 14) and their Jacobian.

    Parameters
    ----------
    p : ndarray, shape (8,)
        Camera parameters in ``PARAM_NAMES`` order (θ in radians).
    g : int
        Sign of Eq. 2 (+1 camera 1, −1 camera 2).
    X, Y : ndarray, shape (N,)
        World points, mm (float64, contiguous).
    u : ndarray, shape (N,)
        Observed pixel coordinates, px.

    Returns
    -------
    r : ndarray, shape (N,)
        Reprojection residuals, px.
    J : ndarray, shape (N, 8) or None
        ∂r/∂p, equal (bit for bit) to :func:`calib.model.jacobian_params`.
    """
    p = np.asarray(p, dtype=float)
    X, Y, u = _kernel_inputs(X, Y, u)
    r = np.empty(X.size)
    _residual(p, float(g), X, Y, u, r)
    if not want_jac:
        return r, None
    J = np.empty((X.size, N_PARAMS))
    _jacobian(p, float(g), X, Y, J)
    return r, J


@dataclass(frozen=True)
class CameraFit:
    """Result of :func:`refine_camera`.

    Attributes: ``camera`` (CameraParams at the optimum), ``residuals_px`` (N,),
    ``jacobian`` (N, 8) at the optimum, ``rms_px``, ``nfev``, ``njev``,
    ``status`` (scipy's), ``message``.
    """

    camera: CameraParams
    residuals_px: np.ndarray
    jacobian: np.ndarray
    rms_px: float
    nfev: int
    njev: int
    status: int
    message: str
    #: Pixel noise σ that weighted the parametrisation's prior rows, px (NaN: no prior).
    prior_sigma_px: float = math.nan


def _check_result(res, what: str):
    if res.status <= 0 or not (np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.fun))):
        raise ConvergenceError(f"{what} did not converge (status {res.status}: "
                               f"{res.message.strip()}) after {res.nfev} evaluations")


def refine_camera(cam0: CameraParams, X_w, Y_w, u_px, *, max_nfev: int | None = None,
                  start_with_k_zero: bool = True, parametrisation=None,
                  sigma_px: float | None = None) -> CameraFit:
    """Levenberg–Marquardt refinement of one camera over all 8 parameters (Eq. 14).

    Parameters
    ----------
    cam0 : CameraParams
        Start, usually :func:`calib.init_linear.init_camera`; its distortion is
        replaced by ``k = 0`` when ``start_with_k_zero`` (as in the paper).
    X_w, Y_w : array-like, shape (N,)
        World points, mm.
    u_px : array-like, shape (N,)
        Observed (distorted) pixel coordinates, px.
    max_nfev : int, optional
        Evaluation budget (default :data:`MAX_NFEV`); exceeding it raises.
    parametrisation : str or Parametrisation, optional
        :mod:`calib.parametrisation` (default ``"eq14"``, the paper's).
    sigma_px : float, optional
        Pixel noise that weights a prior, px; default estimated by an Eq. 14 fit
        first, which is then the prior fit's start.

    Raises
    ------
    ConvergenceError
        If the solver stops without convergence, or the optimum is not finite or
        puts a point behind the camera (``tz <= 0`` or ``Z_c <= 0``).
    """
    par = parse(parametrisation)
    if not par.is_default:
        return _refine_camera_reduced(cam0, X_w, Y_w, u_px, par, max_nfev, start_with_k_zero,
                                      sigma_px)
    X, Y, u = _kernel_inputs(X_w, Y_w, u_px)
    g = cam0.sign
    p0 = cam0.to_vector()
    if start_with_k_zero:
        p0[5:] = 0.0
    n = X.size
    fg = float(g)

    def fun(p):  # LM rejects some steps: compute J only when asked for it
        r = np.empty(n)
        _residual(p, fg, X, Y, u, r)
        return r

    def jac(p):  # + the zero guard column of _lm (the kernel fills columns 0..7)
        J = np.zeros((n, N_PARAMS + 1))
        _jacobian(p, fg, X, Y, J)
        return J

    with np.errstate(all="ignore"):
        res = _lm(fun, jac, p0, X_SCALE, max_nfev or MAX_NFEV)
    _check_result(res, f"refinement of camera {cam0.id} (Eq. 14)")
    r, J = residual_jacobian(res.x, g, X, Y, u)
    cam = _camera_from_vector(cam0, res.x, "Eq. 14", X, Y)
    return CameraFit(camera=cam, residuals_px=readonly(r), jacobian=readonly(J),
                     rms_px=float(np.sqrt(np.mean(r * r))), nfev=int(res.nfev),
                     njev=int(res.njev or 0), status=int(res.status), message=res.message)


def _refine_camera_reduced(cam0, X_w, Y_w, u_px, par: Parametrisation, max_nfev,
                           start_with_k_zero, sigma_px):
    """:func:`refine_camera` under a non-default parametrisation (fixed entries, priors)."""
    X, Y, u = _kernel_inputs(X_w, Y_w, u_px)
    g, n = cam0.sign, X.size
    p0 = cam0.to_vector()
    if start_with_k_zero:
        p0[5:] = 0.0
    if par.has_prior and sigma_px is None:   # σ from Eq. 14's residuals; its optimum starts
        first = refine_camera(cam0, X, Y, u, max_nfev=max_nfev,
                              start_with_k_zero=start_with_k_zero)
        sigma_px = float(np.sqrt(first.residuals_px @ first.residuals_px / (n - N_PARAMS)))
        p0 = first.camera.to_vector()
    # floor: with exact data the prior's weight is immaterial, but must stay > 0
    red = par.reduced(p0, cam0.width_px, max(sigma_px or 0.0, 1e-12), g)
    fg = float(g)

    def fun(z):
        p = red.full(z)
        r = np.empty(n)
        _residual(p, fg, X, Y, u, r)
        return red.residuals(p, r)

    def jac(z):
        J = np.empty((n, N_PARAMS))
        _jacobian(red.full(z), fg, X, Y, J)
        return red.jacobian(J, z)

    with np.errstate(all="ignore"):
        res = least_squares_lm(fun, red.start(), jac, x_scale=X_SCALE[red.free],
                               max_nfev=max_nfev or MAX_NFEV, **LM_TOL)
    _check_result(res, f"refinement of camera {cam0.id} ({par.label()})")
    p = red.full(res.x)
    r, J = residual_jacobian(p, g, X, Y, u)
    cam = _camera_from_vector(cam0, p, par.label(), X, Y)
    return CameraFit(camera=cam, residuals_px=readonly(r), jacobian=readonly(J),
                     rms_px=float(np.sqrt(np.mean(r * r))), nfev=int(res.nfev),
                     njev=int(res.njev or 0), status=int(res.status), message=res.message,
                     prior_sigma_px=float(sigma_px) if par.has_prior else math.nan)


def _camera_from_vector(cam0, p, what, X=None, Y=None):
    if p[0] <= 0 or p[4] <= 0:
        raise ConvergenceError(f"refinement of camera {cam0.id} ({what}) left the valid region "
                               f"(alpha = {p[0]:.6g}, tz = {p[4]:.6g})")
    cam = CameraParams.from_vector(cam0.id, p, width_px=cam0.width_px)
    if X is not None and not np.all(camera_coords(cam, X, Y)[1] > 0):
        raise ConvergenceError(f"refinement of camera {cam0.id} ({what}) converged to a pose "
                               "with calibration points behind the camera")
    return cam


# -- joint stereo fit (Eq. 15) ---------------------------------------------------------

def reflection(phi):
    """In-plane R of ``docs/conventions.md`` ("Stereo pose") and its derivative dR/dφ."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, s], [s, -c]]), np.array([[-s, c], [c, s]])


def relative_pose(cam1: CameraParams, cam2: CameraParams):
    """``(φ, T)`` with ``P_c2 = R(φ) P_c1 + T``: φ = θ1 − θ2 (rad), T (2,) mm."""
    phi = cam1.theta_rad - cam2.theta_rad
    R, _ = reflection(phi)
    return phi, np.array([cam2.tx_mm, cam2.tz_mm]) - R @ np.array([cam1.tx_mm, cam1.tz_mm])


@dataclass(frozen=True)
class StereoFit:
    """Result of :func:`refine_stereo`: both cameras, the relative pose and solver info."""

    cameras: tuple[CameraParams, CameraParams]
    phi_rad: float
    T_mm: np.ndarray
    rms_px: tuple[float, float]
    cost: float
    nfev: int
    njev: int
    status: int
    message: str


def _cam2_vector(q, baseline_mm):
    """Camera 2's (8,) vector and d p2 / d q (8, len(q)) from the joint vector q."""
    p1 = q[:8]
    th1, t1 = p1[2], p1[3:5]
    if baseline_mm is None:
        phi, T = q[10], q[11:13]
        ks = q[13:16]
        dT_dq = np.zeros((2, q.size))
        dT_dq[:, 11:13] = np.eye(2)
        k_cols = slice(13, 16)
    else:  # |T| fixed, T = b (cos β, sin β)
        phi, beta = q[10], q[11]
        T = baseline_mm * np.array([math.cos(beta), math.sin(beta)])
        ks = q[12:15]
        dT_dq = np.zeros((2, q.size))
        dT_dq[:, 11] = baseline_mm * np.array([-math.sin(beta), math.cos(beta)])
        k_cols = slice(12, 15)
    R, dR = reflection(phi)
    t2 = R @ t1 + T
    p2 = np.array([q[8], q[9], th1 - phi, t2[0], t2[1], *ks])
    D = np.zeros((8, q.size))
    D[0, 8] = D[1, 9] = 1.0
    D[2, 2], D[2, 10] = 1.0, -1.0
    D[3:5, 3:5] = R
    D[3:5, 10] = dR @ t1
    D[3:5] += dT_dq
    D[5:8, k_cols] = np.eye(3)
    return p2, D


def refine_stereo(cam1: CameraParams, cam2: CameraParams, obs1, obs2, *,
                  baseline_mm: float | None = None, max_nfev: int | None = None,
                  parametrisation=None, sigma_px=(math.nan, math.nan)) -> StereoFit:
    """Joint refinement of both cameras (Eq. 15), camera 2 given by (R, T) relative to camera 1.

    Unknowns: camera 1's 8 parameters; camera 2's α, u0, k0..k2; and the relative
    pose φ (R of ``docs/conventions.md``) and ``T = (T_x, T_z)`` mm — 16 in all,
    the same as two separate cameras, so unconstrained the cost separates and
    the optimum equals the per-camera optima of Eq. 14 (``docs/method.md``).
    With ``baseline_mm`` the distance between the projection centres,
    ``|T|``, is held at that value (T = b(cos β, sin β), 15 unknowns), which
    couples the cameras.

    Parameters
    ----------
    cam1, cam2 : CameraParams
        Start (e.g. the per-camera optima); distortion is kept.
    obs1, obs2 : tuple of 3 arrays, each shape (N_k,)
        ``(X_w mm, Y_w mm, u px)`` of each camera.
    baseline_mm : float, optional
        Known distance between the two projection centres, mm.
    parametrisation, sigma_px :
        As for :func:`refine_camera`, applied to both cameras (``sigma_px``, one
        per camera, weights the priors: :attr:`CameraFit.prior_sigma_px`).

    Raises
    ------
    ConvergenceError
        If the solver stops without convergence or leaves the valid region.
    """
    X1, Y1, u1 = _kernel_inputs(*obs1)
    X2, Y2, u2 = _kernel_inputs(*obs2)
    n1 = X1.size
    phi, T = relative_pose(cam1, cam2)
    p1, p2 = cam1.to_vector(), cam2.to_vector()
    if baseline_mm is None:
        q0 = np.concatenate([p1, p2[:2], [phi], T, p2[5:]])
        scale = np.concatenate([X_SCALE, X_SCALE[:2], [0.01, 10.0, 10.0], X_SCALE[5:]])
    else:
        if not (baseline_mm > 0 and math.isfinite(baseline_mm)):
            raise InputError(f"baseline_mm must be finite and > 0, got {baseline_mm}")
        q0 = np.concatenate([p1, p2[:2], [phi, math.atan2(T[1], T[0])], p2[5:]])
        scale = np.concatenate([X_SCALE, X_SCALE[:2], [0.01, 0.01], X_SCALE[5:]])
    n = n1 + X2.size

    def fun(q):
        pp2, _ = _cam2_vector(q, baseline_mm)
        r = np.empty(n)
        _residual(q[:8], 1.0, X1, Y1, u1, r[:n1])
        _residual(pp2, -1.0, X2, Y2, u2, r[n1:])
        return r

    def jac(q):
        pp2, D = _cam2_vector(q, baseline_mm)
        J1 = np.empty((n1, N_PARAMS))
        J2 = np.empty((X2.size, N_PARAMS))
        _jacobian(q[:8], 1.0, X1, Y1, J1)
        _jacobian(pp2, -1.0, X2, Y2, J2)
        J = np.zeros((n, q.size + 1))        # + the zero guard column of _lm
        J[:n1, :8] = J1
        J[n1:, :q.size] = J2 @ D
        return J

    par = parse(parametrisation)
    with np.errstate(all="ignore"):
        if par.is_default:
            res = _lm(fun, jac, q0, scale, max_nfev or MAX_NFEV)
        else:
            red = joint_reduced(par, q0, baseline_mm is not None, cam1.width_px, sigma_px)
            res = least_squares_lm(lambda z: red.residuals(red.full(z), fun(red.full(z))),
                                   red.start(), lambda z: red.jacobian(jac(red.full(z))[:, :-1], z),
                                   x_scale=scale[red.free], max_nfev=max_nfev or MAX_NFEV,
                                   **LM_TOL)
            res.x, res.fun = red.full(res.x), res.fun[:n]
    _check_result(res, "joint stereo refinement (Eq. 15)")
    pp2, _ = _cam2_vector(res.x, baseline_mm)
    c1 = _camera_from_vector(cam1, res.x[:8], "Eq. 15", X1, Y1)
    c2 = _camera_from_vector(cam2, pp2, "Eq. 15", X2, Y2)
    r = res.fun
    phi, T = relative_pose(c1, c2)
    return StereoFit(cameras=(c1, c2), phi_rad=phi, T_mm=readonly(T),
                     rms_px=(float(np.sqrt(np.mean(r[:n1] ** 2))),
                             float(np.sqrt(np.mean(r[n1:] ** 2)))),
                     cost=float(0.5 * r @ r), nfev=int(res.nfev), njev=int(res.njev or 0),
                     status=int(res.status), message=res.message)
