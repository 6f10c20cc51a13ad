"""The placement prior's σ: stated by the user, or estimated from the data (``"auto"``).

SYNOPSIS::

    import calib
    m = calib.calibrate(obs_df, method="wang2022p", placement_sigma_mm="auto")
    b = m.fit_info["placement"]
    b["prior_sigma_mm"], b["prior_sigma_mode"]        # S estimated, mm; "auto"
    b["prior_redundancy"], b["prior_n"]               # r = tr(I − C Λ), of 3n pose priors

The joint fit of :mod:`calib.placement_fit` weighs each translation's pose ``(dx, dy, ψ)``
by a prior ``N(0, S² W)``, ``W = diag(1, 1, 1 / L_t²)`` (mm², rad²; L_t the lever arm of
ψ). A user states S (``--placement-sigma-mm S``), or lets the data estimate it
(``--placement-sigma-mm auto``): S is then a variance component, estimated by restricted
maximum likelihood (REML; Harville 1977, J. Am. Stat. Assoc. 72:320) on the joint fit
linearised at its optimum (:class:`Linearised`). With ``J_F`` the whitened rows of fixed
variance (the pixels over σ_k, and the rods' priors when fitted) at the optimum ``q*``,
``r_F`` their residuals, and the pose priors' rows ``(w0 / S) ⊙ pose`` (w0 = 1 / √diag W):

    −2 log L_R(S) = log det N(S) + 2 n_p log S + min_q Φ_S(q) + const,
    N(S) = J_FᵀJ_F + diag(0, w0² / S², 0),  Φ_S(q) = |r_F + J_F (q − q*)|² + |w0 ⊙ pose / S|²

(the marginal likelihood of the pixels with the poses integrated over their prior and
the cameras over a flat one; n_p = 3n pose unknowns). It is minimised over log S on
[:data:`AUTO_FLOOR_MM`, :data:`AUTO_CAP_MM`] (:func:`reml_scatter`), then the joint fit
is solved again at the new S, until S moves by less than ``SIGMA_RTOL``: the same
fixed point as the pixels' σ̂ of :func:`calib.placement_fit.fit_placement`. At an
interior optimum the REML score equation is Helmert's/Förstner's variance-component
equation ``S² = poseᵀ W⁻¹ pose / r`` with the prior group's redundancy
``r = Σ_i (1 − C_ii / σ_i²) = tr(I − C Λ)`` (C the posterior covariance, Λ the prior's
information; :func:`redundancy`), which ``tests/test_placement_auto.py`` checks.

The posterior covariance at Ŝ treats Ŝ as known. :func:`kackar_harville` adds what Ŝ's
own uncertainty moves the estimate by (Kackar & Harville 1984, J. Am. Stat. Assoc.
79:853): ``C + var(log Ŝ) g gᵀ``, ``g = ∂q̂/∂log S = 2 C Λ q̂`` and ``var(log Ŝ) =
2 / (∂²(−2 log L_R)/∂(log S)²)``. At a bound (the data ask for less than the floor, or
more than the cap) the estimate is one-sided and no term is added. Limits and
measurements: ``docs/method.md``, "Estimating the placement".
"""

from __future__ import annotations

import math

import numpy as np

from .defaults import DEFAULT_PLACEMENT_SIGMA_MM
from .errors import InputError

#: The value of ``placement_sigma_mm`` (``--placement-sigma-mm``) that estimates S.
AUTO = "auto"
#: Least S of ``auto``, mm (ours: 1 µm, below any map a target is placed by, and where
#: the fit is Wang's within ~1e-4 mm: the difference falls as S², docs/method.md).
AUTO_FLOOR_MM = 1e-3
#: Largest S of ``auto``, mm (ours: a target 1 cm off its map is a blunder, not a
#: tolerance; the joint fit stays linear to S ≈ 100 mm, docs/method.md).
AUTO_CAP_MM = 10.0
#: Where ``auto`` starts, mm: the issue's stated tolerance, 0.5 mm (:mod:`calib.defaults`).
AUTO_START_MM = DEFAULT_PLACEMENT_SIGMA_MM
#: Most ``auto``'s S may grow in one pass (ours: the first pass's linearisation, at the
#: start's S, underestimates how far the poses would go; a jump to 20× S once left the joint
#: fit unconverged at s = 5 mm, analytic; 4× reaches any S in the range in a few passes).
AUTO_GROWTH = 4.0
#: Tolerance of the 1-D search in log S (ours: 1e-4 of S, far below the 3 % fixed point).
LOG_XATOL = 1e-4


def check_sigma_mm(value, what: str = "placement_sigma_mm") -> float:
    """``value`` as a finite float > 0 (mm); InputError naming ``what`` otherwise."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number of mm, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{what} must be finite and > 0 mm, got {value!r}")
    return v


def check_sigma_or_auto(value, what: str = "placement_sigma_mm"):
    """``"auto"`` (any case, spaces stripped) or :func:`check_sigma_mm` of ``value``."""
    if isinstance(value, str) and value.strip().lower() == AUTO:
        return AUTO
    try:
        return check_sigma_mm(value, what)
    except InputError as exc:
        raise InputError(f"{exc} (or 'auto': estimated from the data)") from None


class Linearised:
    """The joint fit linearised at its optimum for a prior σ S₀, reduced to the poses
    (module docstring), from the posterior alone: no new evaluation or factorisation.

    Arguments: ``C_pose`` (n_p, n_p), the pose block of the posterior covariance at S₀
    (mm², rad²; the cameras and rod offsets marginalised); ``pose_est`` (n_p,) the
    poses at that optimum; ``w0`` (n_p,) their prior weights at S = 1 mm (1/mm, and
    rad⁻¹ per mm for ψ); ``S0_mm`` the S of that fit.

    In the prior-whitened poses ``v = w0 ⊙ pose`` the posterior is ``C̃ = C_pose w0 w0ᵀ``
    and what the fixed-variance rows (pixels, rods' priors) say about the poses, with the
    other unknowns eliminated, is ``K̃ = C̃⁻¹ − I / S₀²``, their gradient at the optimum
    balancing the prior's: ``|…|² = vᵀK̃v − 2 h̃ᵀv + const`` with ``h̃ = C̃⁻¹ v*`` (v* the
    optimum). With
    ``K̃ = U diag(λ) Uᵀ`` and ``h_i = (Uᵀh̃)_i``,

        −2 log L_R(S) = Σ_i log(1 + λ_i S²) − S² h_i² / (1 + λ_i S²) + const

    (:meth:`criterion`): each term one direction of the poses; those the pixels do not
    see (λ_i ≈ 0: the gauge) count for nothing. Exact for a linear model at its exact
    optimum; the joint fit's last pass stops where a step would move the unknowns by
    < 1e-4 of their σ."""

    def __init__(self, C_pose, pose_est, w0, S0_mm: float):
        w0 = np.asarray(w0, float)
        Cw = np.asarray(C_pose, float) * np.outer(w0, w0)
        Ci = np.linalg.inv(0.5 * (Cw + Cw.T))
        lam, U = np.linalg.eigh(Ci - np.eye(w0.size) / S0_mm ** 2)
        self.lam = np.maximum(lam, 0.0)           # ≥ 0: information; rounding at the gauge
        self.h2 = (U.T @ (Ci @ (w0 * np.asarray(pose_est, float)))) ** 2

    def criterion(self, log_S):
        """−2 log L_R at S = exp(log_S) mm, up to a constant; ``log_S`` scalar or array."""
        x = np.exp(2.0 * np.asarray(log_S, float))[..., None]
        a = 1.0 + self.lam * x
        return np.sum(np.log(a) - x * self.h2 / a, axis=-1)

    def slope(self, log_S: float) -> float:
        """∂(−2 log L_R)/∂(log S) at S = exp(log_S) mm."""
        x = math.exp(2.0 * log_S)
        a = 1.0 + self.lam * x
        return float(2.0 * x * np.sum(self.lam / a - self.h2 / a ** 2))

    def curvature(self, log_S: float) -> float:
        """∂²(−2 log L_R)/∂(log S)² at S = exp(log_S) mm."""
        x = math.exp(2.0 * log_S)
        a = 1.0 + self.lam * x
        f_x = np.sum(self.lam / a - self.h2 / a ** 2)
        f_xx = np.sum(-self.lam ** 2 / a ** 2 + 2.0 * self.lam * self.h2 / a ** 3)
        return float(4.0 * x * f_x + 4.0 * x * x * f_xx)


#: Points of the coarse search over log S between the floor and the cap (ours: ~0.15 in
#: log S apart, so that the criterion's least grid point brackets its global minimum).
GRID = 64


def reml_scatter(lin: Linearised, lo_mm: float = AUTO_FLOOR_MM, hi_mm: float = AUTO_CAP_MM):
    """The REML estimate of S on a linearised joint fit (module docstring).

    A grid of :data:`GRID` values of log S brackets the global minimum between the least
    grid point's neighbours; there a safeguarded Newton iteration on the slope (bisection
    where a step leaves the bracket) finds it to :data:`LOG_XATOL`.

    Returns
    -------
    S_mm : float
        In ``[lo_mm, hi_mm]``.
    log_sd : float
        sd of log Ŝ, ``sqrt(2 / curvature)`` (``nan`` at a bound, or where the criterion
        is not convex there).
    bound : str or None
        ``"floor"`` or ``"cap"`` when Ŝ is at that bound (the criterion still falls
        towards it), else None.
    """
    grid = np.linspace(math.log(lo_mm), math.log(hi_mm), GRID)
    k = int(np.argmin(lin.criterion(grid)))
    if (k == 0 and lin.slope(grid[0]) >= 0) or (k == GRID - 1 and lin.slope(grid[-1]) <= 0):
        return float(math.exp(grid[k])), float("nan"), "floor" if k == 0 else "cap"
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, GRID - 1)]
    t = grid[k]
    for _ in range(60):
        g, c = lin.slope(t), lin.curvature(t)
        if g > 0:
            hi = t
        else:
            lo = t
        step = -g / c if c > 0 else math.inf
        t_new = t + step if lo < t + step < hi else 0.5 * (lo + hi)
        if abs(t_new - t) < LOG_XATOL or hi - lo < LOG_XATOL:
            t = t_new
            break
        t = t_new
    c = lin.curvature(t)
    return math.exp(t), math.sqrt(2.0 / c) if c > 0 else float("nan"), None


def redundancy(h_prior) -> float:
    """The pose-prior group's redundancy ``r = Σ (1 − h_i)``, h_i the hat matrix's
    diagonal over the pose priors' rows (= C_ii / σ_i², the posterior's share of the
    prior's variance): how many of the n_p pose priors the pixels outweigh."""
    return float(np.sum(1.0 - np.asarray(h_prior, float)))


def kackar_harville(C, q, pose, prior_w, log_sd: float):
    """The covariance ``C`` (n_q, n_q) with Ŝ's uncertainty added (module docstring).

    ``q`` (n_q,) the estimate, ``pose`` the pose unknowns' indices, ``prior_w`` (n_p,)
    their prior weights 1/σ_i at Ŝ, ``log_sd`` the sd of log Ŝ (:func:`reml_scatter`);
    ``nan`` (a bound): ``C`` unchanged. Returns ``(C', g)``, g = ∂q̂/∂log S (n_q,)."""
    g = 2.0 * (C[:, pose] @ (np.asarray(prior_w) ** 2 * q[pose]))
    if not math.isfinite(log_sd):
        return C, g
    return C + (log_sd ** 2) * np.outer(g, g), g


__all__ = ["AUTO", "AUTO_CAP_MM", "AUTO_FLOOR_MM", "AUTO_GROWTH", "AUTO_START_MM", "GRID",
           "LOG_XATOL", "Linearised", "check_sigma_mm", "check_sigma_or_auto", "kackar_harville",
           "redundancy", "reml_scatter"]
