"""``method="wang2022p"``: Wang et al.'s calibration with each translation's placement fitted.

SYNOPSIS::

    import calib
    model = calib.calibrate(obs_df, method="wang2022", estimate_placement=True,
                            placement_sigma_mm="auto")   # = method="wang2022p"; or S in mm
    model.fit_info["placement"]["offset_mm"]             # (dx, dy) per translation, mm
    model.cross_covariance                               # cov(camera 1, camera 2), (8, 8)

The paper's fit (:mod:`calib.wang2022`, Eq. 10–15) gives the start; then one joint
Levenberg–Marquardt fit over both cameras' 8 parameters, every translation's pose
``(dx, dy, ψ)`` (:mod:`calib.placement`) and, optionally, every rod's offset on the
target, minimises

    Σ_k Σ_i (u_k(p_k; P_i) − u_ki)² / σ_k²  +  Σ_t (dx_t² + dy_t²) / S²  +  Σ_t ψ_t² L_t² / S²
                                            (+ Σ_i |δ_i|² / σ_rod²)

(Eq. 15 with ``P`` for the map's ``(X_w, Y_w)``). The priors fix the gauge (a rigid
motion of the whole rig and every placement together changes no pixel). The
covariance is the inverse of the whitened normal matrix over all unknowns; the
cameras' blocks and their cross block go into the model, so that ``measure``'s σ
includes what the placements leave uncertain. S stated, or estimated from the data
(``"auto"``, the default: :mod:`calib.placement_prior`). Derivation, gauge, the limits
S → 0 (Wang's fit) and S → ∞: ``docs/method.md``, "Estimating the placement"."""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_triangular

from . import lens
from . import uncertainty as unc
from .defaults import DEFAULT_PLACEMENT_SIGMA
from .errors import ConvergenceError, DistortionNotInvertibleError
from .init_linear import init_camera
from .lm import least_squares_lm
from .model import DEFAULT_WIDTH_PX, N_PARAMS, CameraParams, camera_coords
from .placement import layout_of, placement_block, pose_jacobian, rods_placed
from .placement_prior import (
    AUTO,
    AUTO_GROWTH,
    AUTO_START_MM,
    Linearised,
    check_sigma_mm,
    check_sigma_or_auto,
    kackar_harville,
    redundancy,
    reml_scatter,
)
from .refine import LM_TOL, MAX_NFEV, X_SCALE, refine_camera, residual_jacobian
from .stereo_model import StereoModel

#: Least pixel σ that weighs the joint fit, px (ours). Below it the pixels would outweigh
#: the priors on the directions they barely see (a common scale in Y and shear of all the
#: placements, seen only through the lens terms: docs/method.md), and any systematic
#: remainder, such as a bias correction's, would be amplified ~1e4-fold along them.
#: 0.01 px is below every detector here (256-spp renders: 0.05 px; the bias model's
#: accuracy: 0.013 px); noise-free data are still recovered exactly (any weights do).
SIGMA_FLOOR_PX = 0.01
#: Passes of the σ̂ fixed point (σ weighs the fit, the fit's residuals give σ̂) at most, and
#: the relative change of σ̂ that ends it (ours: 3 % of σ moves the poses by ~3 % of their σ;
#: from wang2022's σ̂, which placement errors inflate ~5-fold, it takes 3–4 passes).
SIGMA_PASSES = 8
SIGMA_RTOL = 0.03
#: The optimiser's typical size of dx, dy (mm) and ψ (rad), and of a rod offset (mm).
POSE_SCALE = np.array([0.1, 0.1, 1e-4])
ROD_SCALE = 0.01


class JointProblem:
    """The whitened residuals and Jacobian of the joint fit (module docstring).

    Unknowns ``q = [p1 (8), p2 (8), poses (3n), rod offsets (2M, with rod_sigma_mm)]``
    (θ and ψ in rad, offsets mm). Arguments: ``layout`` (:class:`calib.placement.Layout`),
    ``per_camera`` (``{1: (X_w, Y_w, u), 2: ...}``: map mm, pixels px), ``sigma_px`` (σ per
    camera, px), ``sigma_mm`` (S, mm), ``rod_sigma_mm`` (mm or None), ``width_px``.
    Rows of :meth:`evaluate`: camera 1's pixels / σ1, camera 2's / σ2, then the priors
    ``pose / σ_pose`` (dimensionless).
    """

    def __init__(self, layout, per_camera, sigma_px, sigma_mm, rod_sigma_mm, width_px):
        self.lay = layout
        self.u = [np.asarray(per_camera[k][2], dtype=float) for k in (1, 2)]
        self.n = [u.size for u in self.u]
        self.s = [max(float(v), SIGMA_FLOOR_PX) for v in sigma_px]
        self.nt, self.nr = layout.n_translations, layout.n_rods
        self.rods = rod_sigma_mm is not None
        self.n_q = 2 * N_PARAMS + 3 * self.nt + (2 * self.nr if self.rods else 0)
        w = np.column_stack([np.full(self.nt, sigma_mm), np.full(self.nt, sigma_mm),
                             sigma_mm / np.maximum(layout.half_length_mm, 1e-300)])
        self.prior_w = 1.0 / w.ravel()                      # 1/σ of each pose unknown
        if self.rods:
            self.prior_w = np.concatenate([self.prior_w, np.full(2 * self.nr, 1 / rod_sigma_mm)])
        self.o_pose = 2 * N_PARAMS
        self._last = None        # (q, raw(q)): LM asks for J at the q it has just evaluated
        self._rows = (np.arange(self.n[0]), np.arange(self.n[0], self.n[0] + self.n[1]))

    def split(self, q):
        poses = q[self.o_pose:self.o_pose + 3 * self.nt].reshape(self.nt, 3)
        rods = q[self.o_pose + 3 * self.nt:].reshape(self.nr, 2) if self.rods else None
        return q[:N_PARAMS], q[N_PARAMS:2 * N_PARAMS], poses, rods

    def raw(self, q):
        """Per camera ``(r (N_k,) px, J_p (N_k, 8), J_w (N_k, 2))`` at the placed rods.

        The numba kernels of Eq. 14 (:func:`calib.refine.residual_jacobian`); ∂u/∂(X, Y)
        from its tx, tz columns, since X and Y enter Eq. 2 only through X_c and Z_c:
        ∂u/∂X = −sin θ ∂u/∂tx + g cos θ ∂u/∂tz, ∂u/∂Y = cos θ ∂u/∂tx + g sin θ ∂u/∂tz."""
        if self._last is not None and np.array_equal(self._last[0], q):
            return self._last[1]
        p1, p2, poses, rods = self.split(q)
        P = rods_placed(self.lay, poses, rods)
        out = []
        for k, p, g in ((1, p1, 1.0), (2, p2, -1.0)):
            Pk = P[self.lay.row_rod[k - 1]]
            r, Jp = residual_jacobian(p, g, Pk[:, 0], Pk[:, 1], self.u[k - 1])   # (copies X, Y)
            s, c = math.sin(p[2]), math.cos(p[2])
            Jw = np.column_stack([-s * Jp[:, 3] + g * c * Jp[:, 4],
                                  c * Jp[:, 3] + g * s * Jp[:, 4]])
            out.append((r, Jp, Jw))
        self._last = (np.array(q, dtype=float), out)
        return out

    def residuals(self, q):
        return self.evaluate(q, want_jac=False)[0]

    def jacobian(self, q):
        return self.evaluate(q)[1]

    def evaluate(self, q, want_jac=True):
        """Whitened residuals (N1 + N2 + priors,) and, with ``want_jac``, their Jacobian."""
        _, _, poses, rods = self.split(q)
        if not (q[0] > 0 and q[4] > 0 and q[N_PARAMS] > 0 and q[N_PARAMS + 4] > 0):
            return np.full(sum(self.n) + self.n_q - self.o_pose, np.inf), None  # α, tz > 0
        raw = self.raw(q)
        r = np.concatenate([raw[0][0] / self.s[0], raw[1][0] / self.s[1],
                            self.prior_w * q[self.o_pose:]])
        if not want_jac:
            return r, None
        J = np.zeros((r.size, self.n_q))
        row = 0
        for k in (1, 2):
            _, Jp, Jw = raw[k - 1]
            n, s = self.n[k - 1], self.s[k - 1]
            rows = self._rows[k - 1]
            J[row:row + n, (k - 1) * N_PARAMS:k * N_PARAMS] = Jp / s
            D, R = pose_jacobian(self.lay, poses, k, rods)
            col = self.o_pose + 3 * self.lay.row_translation(k)  # its translation's dx
            J[rows, col] = Jw[:, 0] / s                                # ∂P/∂d = I
            J[rows, col + 1] = Jw[:, 1] / s
            J[rows, col + 2] = (Jw[:, 0] * D[:, 0, 2] + Jw[:, 1] * D[:, 1, 2]) / s
            if self.rods:
                h = np.einsum("ni,nij->nj", Jw, R) / s
                rr = self.lay.row_rod[k - 1][:, None]           # its rod's δx, δy columns
                J[rows[:, None], self.o_pose + 3 * self.nt + 2 * rr + [0, 1]] = h
            row += n
        J[row:, self.o_pose:] = np.diag(self.prior_w)
        return r, J

    def scale(self):
        rods = [np.full(2 * self.nr, ROD_SCALE)] if self.rods else []
        return np.concatenate([X_SCALE, X_SCALE, np.tile(POSE_SCALE, self.nt), *rods])


#: Gauss–Newton stops when its step would lower the whitened cost by less than this:
#: the step's Mahalanobis length is then below 1e-4 of the unknowns' standard deviations
#: (ours: negligible against the noise, and reached in a few steps where a tolerance on
#: the unknowns would creep along the flat u0–θ–tx–k0 valley of Eq. 14).
GN_GAIN_TOL = 1e-8
#: Gauss–Newton iterations (each with up to 8 step halvings) before LM takes over.
GN_MAX_ITER = 30


def _gauss_newton(prob: JointProblem, q0, gain_tol: float = GN_GAIN_TOL):
    """Gauss–Newton with step halving from a start near the optimum (wang2022's cameras,
    poses 0). Returns ``(q, J, evaluations, (Q, R, d))`` with ``Q R`` the QR factors of
    ``J diag(d)`` at ``q`` (d the unknowns' scales), or None if it stalls (then LM runs)."""
    d = prob.scale()
    q = np.array(q0, dtype=float)
    r, J = prob.evaluate(q)
    cost, n_ev = r @ r, 1
    for _ in range(GN_MAX_ITER):
        Js = J * d
        Qm, Rm = np.linalg.qr(Js)
        z = solve_triangular(Rm, -(Qm.T @ r), check_finite=False)   # J, r finite: evaluate
        gain = float(np.sum((Js @ z) ** 2))          # the step's predicted decrease
        if gain <= gain_tol:
            return q, J, n_ev, (Qm, Rm, d)
        t = 1.0
        for _ in range(8):
            q_new = q + t * d * z
            r_new, J_new = prob.evaluate(q_new)
            n_ev += 1
            cost_new = r_new @ r_new
            if np.isfinite(cost_new) and cost_new < cost and J_new is not None:
                break
            t *= 0.5
        else:
            return None
        q, r, J, cost = q_new, r_new, J_new, cost_new
    return None


def _solve(prob: JointProblem, q0, max_nfev, gain_tol: float = GN_GAIN_TOL):
    """The optimum: Gauss–Newton (:func:`_gauss_newton`), else LM (:mod:`calib.lm`)."""
    with np.errstate(all="ignore"):
        gn = _gauss_newton(prob, q0, gain_tol)
        if gn is not None:
            q, J, nfev, factor = gn
        else:
            res = least_squares_lm(prob.residuals, q0, prob.jacobian, x_scale=prob.scale(),
                                   max_nfev=max_nfev or MAX_NFEV, **LM_TOL)
            if res.status <= 0:
                raise ConvergenceError(f"joint fit of cameras and placements did not converge "
                                       f"(status {res.status}: {res.message.strip()}) after "
                                       f"{res.nfev} evaluations")
            q, J, nfev = res.x, prob.jacobian(res.x), int(res.nfev)
            d = prob.scale()
            factor = (*np.linalg.qr(J * d), d)
    if not np.all(np.isfinite(q)):
        raise ConvergenceError("joint fit of cameras and placements gave non-finite values")
    for k, p in ((1, q[:N_PARAMS]), (2, q[N_PARAMS:2 * N_PARAMS])):
        if p[0] <= 0 or p[4] <= 0:
            raise ConvergenceError(f"joint fit of cameras and placements left the valid "
                                   f"region for camera {k} (alpha = {p[0]:.6g}, tz = {p[4]:.6g})")
    return q, factor, nfev


def _covariance(factor):
    """``(JᵀJ)⁻¹`` of the whitened Jacobian and the hat matrix's diagonal from the QR
    factors ``J diag(d) = Q R`` (:func:`_gauss_newton`): ``C = D R⁻¹ R⁻ᵀ D`` and
    ``h = rowsums(Q²)``. Never the normal matrix: the pixels' rows outweigh the priors'
    by up to ~1e4, and squaring that condition would lose the priors' digits."""
    Qm, Rm, d = factor
    # inv, not solve_triangular(R, I): scipy's multi-column triangular solve took ~18 ms
    # here (BLAS threads), inv 0.05 ms; R is triangular, so LU needs no pivoting
    W = d[:, None] * np.linalg.inv(Rm)
    C = W @ W.T
    return 0.5 * (C + C.T), np.einsum("ij,ij->i", Qm, Qm)


def fit_placement(per_camera, layout, start, *, sigma_px=None,
                  sigma_mm=DEFAULT_PLACEMENT_SIGMA, rod_sigma_mm=None,
                  width_px: int = DEFAULT_WIDTH_PX, max_nfev=None):
    """The joint fit of cameras and placements (module docstring), from a wang2022 model.

    Parameters
    ----------
    per_camera : dict
        ``{1: (X_w, Y_w, u), 2: ...}`` (:func:`calib.observations.validate_observations`),
        map positions mm, pixels px.
    layout : calib.placement.Layout
        Of the same table (:func:`calib.placement.layout_of`).
    start : StereoModel
        Wang's per-camera fits (``_start``): the cameras' start and, without ``sigma_px``,
        the first σ.
    sigma_px : float or (float, float), optional
        Known pixel noise per camera (0, "exact", counts as unknown: the priors need a
        finite weight against the pixels); default σ̂_k² = SSR_k / (N_k − h_k) with h_k the
        hat matrix's trace over camera k's rows (its effective number of unknowns), at
        the fixed point of "σ weighs the fit, the fit gives σ̂" (from the start's σ, which
        the placement errors inflate; a first pass to a loose tolerance, then full fits
        until σ̂ changes by < :data:`SIGMA_RTOL`).
    sigma_mm : float or "auto"
        The map's placement tolerance S: prior σ of dx, dy (mm); ψ's is S / L_t. ``"auto"``:
        S estimated by REML in the same fixed point as σ̂, the covariance given Ŝ's own
        uncertainty (:mod:`calib.placement_prior`).
    rod_sigma_mm : float, optional
        Prior σ of each rod's offset on the target (its precision), mm; None: rods
        exactly where the target's drawing says (no rod unknowns).

    Returns
    -------
    q : ndarray (n_q,)
        The unknowns at the optimum: p1 (8), p2 (8), poses (3n), rod offsets (2M).
    C : ndarray (n_q, n_q)
        Their covariance (px, mm, rad as each).
    sigma : (float, float)
        The σ per camera that weighted the fit, px (at least :data:`SIGMA_FLOOR_PX`).
    raw : list
        Per camera ``(residual (N_k,) px, J_p, J_w)`` at the optimum.
    nfev : int
    prior : dict
        S and how it came about: :func:`calib.placement.placement_block`'s ``prior``.
    """
    given = None if sigma_px is None else unc.per_camera(sigma_px, "sigma_px")
    if given is not None and min(given) <= 0:   # "exact pixels": the priors still need a
        given = None                            # finite weight, so weigh by σ̂ (our choice)
    sigma = tuple(max(v, SIGMA_FLOOR_PX) for v in given or (
        s if s > 0 else r * math.sqrt(n / max(n - N_PARAMS, 1))
        for s, r, n in zip(start.sigma_px, start.rms_px, start.n_points)))
    q0 = np.concatenate([start.cameras[0].to_vector(), start.cameras[1].to_vector(),
                         np.zeros(3 * layout.n_translations),
                         np.zeros(2 * layout.n_rods if rod_sigma_mm is not None else 0)])
    auto, q_start = sigma_mm == AUTO, q0
    pose = np.arange(2 * N_PARAMS, 2 * N_PARAMS + 3 * layout.n_translations)
    S = AUTO_START_MM if auto else float(sigma_mm)
    est = {"mode": "auto" if auto else "stated"}
    nfev, fixed = 0, given is not None and not auto     # nothing to estimate: one pass
    for k in range(SIGMA_PASSES):
        prob = JointProblem(layout, per_camera, sigma, S, rod_sigma_mm, width_px)
        # the first pass (wang2022's σ̂, S's start) only weighs the next: it stops at 0.1 σ
        q, factor, n_ev = _solve(prob, q0, max_nfev, GN_GAIN_TOL if fixed or k else 1e-2)
        nfev += n_ev
        C, h = _covariance(factor)
        raw = prob.raw(q)
        if fixed:
            break
        hk = (h[:prob.n[0]].sum(), h[prob.n[0]:sum(prob.n)].sum())
        new = sigma if given is not None else tuple(
            max(float(np.sqrt(r @ r / max(n - e, 1.0))), SIGMA_FLOOR_PX)
            for (r, _, _), n, e in zip(raw, prob.n, hk))
        reml = (reml_scatter(Linearised(C[np.ix_(pose, pose)], q[pose], prob.prior_w[:pose.size]
                                        * S, S)) if auto else (S, math.nan, None))
        new_S = min(reml[0], AUTO_GROWTH * S)
        moved = max(abs(a / b - 1.0) for a, b in zip((*new, new_S), (*sigma, S)))
        if (k and moved < SIGMA_RTOL) or k == SIGMA_PASSES - 1:   # a full fit at its own
            break                                                  # fixed point (to 3 %)
        # auto: each pass from the start, as a stated S is fitted (from an optimum at another
        sigma, S, q0 = new, new_S, q_start if auto else q   # S: a worse minimum, at times)
    est.update(sigma_mm=S, redundancy=redundancy(h[sum(prob.n):sum(prob.n) + pose.size]),
               n=int(pose.size))
    if auto:        # Ŝ's own uncertainty, at the optimum (placement_prior.kackar_harville)
        est["log_sd"], est["bound"] = reml[1:]
        C, _ = kackar_harville(C, q, pose, prob.prior_w[:pose.size], est["log_sd"])
    return q, C, sigma, raw, nfev, est


def _start(per_camera, width_px):
    """Wang's per-camera fits (Eq. 10–14, :mod:`calib.wang2022`'s first steps) as the start:
    cameras, σ̂ = sqrt(SSR / (N − 8)), RMS. Eq. 15 would change nothing (``docs/method.md``),
    and the covariances and lens checks belong to the joint fit's result."""
    fits = {}
    for cid in (1, 2):
        X, Y, u = per_camera[cid]
        fits[cid] = refine_camera(init_camera(cid, X, Y, u, width_px=width_px), X, Y, u)
    cams = tuple(fits[k].camera for k in (1, 2))
    n = tuple(per_camera[k][0].size for k in (1, 2))
    rms = tuple(fits[k].rms_px for k in (1, 2))
    info = {f"camera{k}": {"nfev": f.nfev, "njev": f.njev, "status": f.status}
            for k, f in fits.items()}
    return StereoModel(method="wang2022", cameras=cams,
                       lens_coeffs=tuple(lens.eq7_coeffs(c.k) for c in cams),
                       sigma_px=tuple(r * math.sqrt(m / (m - N_PARAMS)) for r, m in zip(rms, n)),
                       rms_px=rms, n_points=n, fit_info=info)


def fit(observations, per_camera: dict, *, sigma_px=None, width_px: int = DEFAULT_WIDTH_PX,
        parametrisation=None, placement_sigma_mm=None, rod_sigma_mm=None) -> StereoModel:
    """The registry's fit of ``wang2022p`` (:class:`calib.methods.Method`).

    ``observations`` is the validated table (with ``translation``), ``per_camera`` its
    arrays; ``placement_sigma_mm`` the map's tolerance S, mm, or ``"auto"`` (the default,
    :data:`calib.defaults.DEFAULT_PLACEMENT_SIGMA`), ``rod_sigma_mm`` the target's
    precision (None: not estimated); the rest as :func:`calib.wang2022.calibrate_arrays`.

    Raises
    ------
    InputError
        No ``translation`` column, a bad σ; DegenerateDataError: a translation with
        fewer rods than its pose needs. ConvergenceError, DistortionNotInvertibleError.
    """
    S = check_sigma_or_auto(DEFAULT_PLACEMENT_SIGMA if placement_sigma_mm is None
                            else placement_sigma_mm)
    rod_s = None if rod_sigma_mm is None else check_sigma_mm(rod_sigma_mm, "rod_sigma_mm")
    layout = layout_of(observations)
    start = _start(per_camera, width_px)
    q, C, sigma, raw, nfev, prior = fit_placement(per_camera, layout, start, sigma_px=sigma_px,
                                             sigma_mm=S, rod_sigma_mm=rod_s, width_px=width_px)
    cams = tuple(CameraParams.from_vector(k, q[(k - 1) * N_PARAMS:k * N_PARAMS],
                                          width_px=width_px) for k in (1, 2))
    for cam in cams:            # Eq. 7 must increase over the calibration points' x̃
        X_c, Z_c = camera_coords(cam, per_camera[cam.id][0], per_camera[cam.id][1])
        x = X_c / Z_c
        lo, hi = lens.monotonic_interval(lens.eq7_coeffs(cam.k))
        if not (lo < x.min() and x.max() < hi):
            raise DistortionNotInvertibleError(
                f"camera {cam.id}: fitted distortion k=({cam.k0:.6g}, {cam.k1:.6g}, "
                f"{cam.k2:.6g}) is not invertible over the calibrated field (joint fit with "
                "the placements)")
    o, nt = 2 * N_PARAMS, layout.n_translations
    poses = q[o:o + 3 * nt].reshape(nt, 3)
    rods = q[o + 3 * nt:].reshape(-1, 2) if rod_s is not None else None
    block = placement_block(layout, poses, C[o:o + 3 * nt, o:o + 3 * nt], prior, rod_s, rods,
                            None if rods is None else C[o + 3 * nt:, o + 3 * nt:], nfev)
    info = dict(start.fit_info)
    info["placement"] = block
    return StereoModel(method="wang2022p", cameras=cams,
                       lens_coeffs=tuple(lens.eq7_coeffs(c.k) for c in cams),
                       covariance=(C[:8, :8], C[8:16, 8:16]), cross_covariance=C[:8, 8:16],
                       sigma_px=sigma,
                       rms_px=tuple(float(np.sqrt(np.mean(r * r))) for r, _, _ in raw),
                       n_points=(per_camera[1][0].size, per_camera[2][0].size), fit_info=info)


__all__ = ["JointProblem", "POSE_SCALE", "ROD_SCALE", "SIGMA_FLOOR_PX", "SIGMA_PASSES",
           "SIGMA_RTOL", "check_sigma_mm", "fit", "fit_placement"]
