"""Target-layout planner: where to put the rods so that the calibrated rig measures best.

SYNOPSIS::

    from calib.plan import score_layout, plan_layout
    from calib.plan_rig import read_rig, zigzag_placement
    rig = read_rig()                                  # scenes/default.toml (+ a user rig file)
    zz = score_layout(rig, zigzag_placement(rig))     # constraints per rod, predicted σ
    res = plan_layout(rig, seed=0)                    # differential evolution, deterministic
    res.placement                       # (n, 2): rod 0's (X_w, Y_w) per translation, mm
    print(res.comparison())             # planned vs zigzag: mean and worst σ_X, σ_Y

A layout is n placements of the straight target (rods along +X_w, ``spacing_mm``
apart; ``calib.synthetic.target_points``), given by rod 0's (X_w, Y_w) each.
It is scored on the approximate cameras of the rig:

* **Constraints, per rod**: within its translation, its image is at least
  ``gap_px`` from every other rod's in both cameras; no nearer rod hides it
  (:func:`calib.rod_matching.occluded_rods`); the neighbour part of its predicted
  detected-centre bias (the lit-arc shadow, :mod:`calib.layout_bias` over
  :mod:`calib.rod_bias`, with the rig's lasers and rod diameter) is at most
  ``bias_limit_px`` in both cameras.
* **Objective**: the predicted 1σ of points measured over the field (an
  ``nx × ny`` grid) from the calibration's propagated covariance: the
  Cramér–Rao bound ``C_k = σ² (JᵀJ)⁻¹`` of each camera on the layout's points
  (Eq. 14) propagated by ``calib.uncertainty.point_covariance`` (calibration
  part, ``sigma_px = 0`` on the measured pair). Minimised: mean plus worst of
  ``σ_P = √((σ_X² + σ_Y²) / 2)`` over the grid, plus ``bias_weight`` times the
  RMS predicted shadow bias (px) of the layout's rods (the systematic error of the
  calibration points that no lens term absorbs), plus a penalty per violated
  constraint. The search (:func:`plan_layout`) evaluates the shadow bias from a
  table over rod 0's position (:class:`calib.layout_bias.ShadowTable`); every
  reported score uses the model itself.

Frames and units: ``docs/conventions.md``; rig file keys: ``docs/rig.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import differential_evolution

from . import uncertainty as unc
from .defaults import PLAN_BIAS_BOUND_PX
from .errors import DegenerateDataError, RigError
from .layout_bias import ShadowTable, row_bias
from .model import jacobian_params, project
from .plan_rig import (
    DEFAULT_RIG,
    PlanRig,
    field_points,
    layout_points,
    read_rig,
    rig_placement,
    zigzag_placement,
)
from .rod_matching import occluded_rods

_PENALTY = 10.0       # objective added per violating rod, + as much per unit gap shortfall
#: Default bound on a rod's predicted shadow bias, px. Twice the Monte Carlo floor of
#: a detected centre (0.05 px RMS at 256 spp, docs/rendering.md): a shadow bias below it
#: hides in the detection's own scatter, one above it is a systematic error that shows
#: through. On the default rig it rules out the band of rows the far laser grazes
#: (Y_w <~ -370 mm for the 10 mm rods) while leaving the rest of the field open.
BIAS_BOUND_PX = PLAN_BIAS_BOUND_PX
#: Margin of the search's bias bound for the interpolation error of the ShadowTable, px
#: (measured <~ 0.013 px on the default rig, tests/test_plan.py).
TABLE_TOL_PX = 0.03


def predicted_sigma(cameras, X_cal, Y_cal, X_w, Y_w, sigma_px: float = 0.43):
    """Predicted 1σ (σ_X, σ_Y) mm of points measured at ``(X_w, Y_w)`` after calibrating on
    ``(X_cal, Y_cal)`` with i.i.d. pixel noise ``sigma_px`` (Cramér–Rao bound, Eq. 14).

    Raises
    ------
    DegenerateDataError
        If the calibration points do not determine a camera.
    """
    covs = [unc.parameter_covariance(jacobian_params(c, X_cal, Y_cal), sigma_px=sigma_px)[0]
            for c in cameras]
    return unc.sigma_xy(unc.point_covariance(cameras, covs, X_w, Y_w, sigma_px=0.0))


@dataclass(frozen=True)
class LayoutScore:
    """Score of one layout: ``rods`` (per-rod constraints), ``sigma`` (field σ), summaries.

    ``rods`` and ``sigma`` are None when scored ``with_tables=False`` (inside the search).
    """

    placement: np.ndarray
    rods: pd.DataFrame
    sigma: pd.DataFrame
    objective: float
    feasible: bool

    def summary(self) -> dict:
        s = self.sigma
        shadow = self.rods[["shadow_cam1_px", "shadow_cam2_px"]].to_numpy()
        return {"mean_sigma_X_mm": float(s.sigma_X.mean()),
                "max_sigma_X_mm": float(s.sigma_X.max()),
                "mean_sigma_Y_mm": float(s.sigma_Y.mean()),
                "max_sigma_Y_mm": float(s.sigma_Y.max()),
                "min_gap_px": float(self.rods.min_gap_px.min()),
                "max_abs_shadow_px": float(np.nanmax(np.abs(shadow))),
                "rms_shadow_px": float(np.sqrt(np.nanmean(shadow**2))),
                "occluded_rods": int(self.rods.occluded.sum()),
                "violations": int((~self.rods.ok).sum()), "objective": self.objective}


def score_layout(rig: PlanRig, placement, *, sigma_px: float = 0.43, gap_px: float = 15.0,
                 bias_fn="model", bias_limit_px: float = BIAS_BOUND_PX, bias_weight: float = 1.0,
                 bias_table=None, grid=(11, 9), with_tables: bool = True) -> LayoutScore:
    """Constraints per rod and the predicted field uncertainty of a layout.

    Parameters
    ----------
    rig : PlanRig
    placement : array-like, shape (n, 2)
        Rod 0's (X_w, Y_w) per translation, mm.
    sigma_px : float
        Pixel noise of the calibration observations, px (σ scales with it).
    gap_px : float
        Least distance between two rods' images of one translation, px.
    bias_fn : "model", callable or None
        ``"model"`` (default): :func:`calib.layout_bias.row_bias` with
        ``rig.illumination``; the shadow (neighbour) part is constrained and
        counted, the total is reported. A callable ``bias_fn(cameras, lasers,
        rod_diameter_mm, X_w (rods,), Y_w (rods,)) -> ndarray (2, rods)`` (px) is
        taken as the shadow bias of one translation. None: no bias counted.
    bias_limit_px : float
        Largest accepted |shadow bias| per rod in either camera, px
        (:data:`BIAS_BOUND_PX`).
    bias_weight : float
        Weight of the RMS shadow bias (px) in the objective (mm per px).
    bias_table : ShadowTable, optional
        Used instead of ``bias_fn`` for the shadow bias (the search); total not computed.
    grid : (int, int)
        Field points for σ.
    """
    P = np.asarray(placement, dtype=float).reshape(-1, 2)
    n, m = len(P), rig.rods
    X = (P[:, :1] + np.arange(m) * rig.spacing_mm).ravel()
    Y = np.repeat(P[:, 1], m)
    gap = np.full((2, n * m), np.inf)
    occ = np.zeros((2, n * m), bool)
    bias = np.zeros((2, n * m))
    for k, cam in enumerate(rig.cameras):
        u = project(cam, X, Y).reshape(n, m)
        d = np.abs(u[:, :, None] - u[:, None, :]) + np.where(np.eye(m, dtype=bool), np.inf, 0)
        gap[k] = np.nan_to_num(d.min(axis=2), nan=-np.inf).ravel()
        off = ~((u > -0.5) & (u < cam.width_px - 0.5))
        gap[k][off.ravel()] = -np.inf
        for j in range(n):
            occ[k, j * m:(j + 1) * m] = occluded_rods(cam, X[j * m:(j + 1) * m],
                                                     Y[j * m:(j + 1) * m], rig.rod_diameter_mm)
    total = np.full((2, n * m), np.nan)
    if bias_table is not None:
        bias = bias_table.rows(P)
    elif isinstance(bias_fn, str):
        if bias_fn != "model":
            raise ValueError(f"bias_fn must be 'model', a callable or None, got {bias_fn!r}")
        if rig.illumination is None:
            raise RigError("rig: the bias model needs the rig's [[lasers]]")
        for j in range(n):
            sl = slice(j * m, (j + 1) * m)
            total[:, sl], bias[:, sl] = row_bias(rig.cameras, rig.illumination, X[sl], Y[sl])
    elif bias_fn is not None:
        for j in range(n):
            sl = slice(j * m, (j + 1) * m)
            bias[:, sl] = np.asarray(bias_fn(rig.cameras, rig.lasers, rig.rod_diameter_mm,
                                             X[sl], Y[sl]), dtype=float).reshape(2, m)
        total = bias.copy()
    min_gap = gap.min(axis=0)
    with np.errstate(invalid="ignore"):      # NaN: the model finds no spot, a violation
        ok = (min_gap >= gap_px) & ~occ.any(axis=0) & (np.abs(bias).max(axis=0) <= bias_limit_px)
    gx, gy = field_points(rig, *grid)
    try:
        with np.errstate(invalid="ignore"):
            sX, sY = predicted_sigma(rig.cameras, X, Y, gx, gy, sigma_px)
        sP = np.sqrt(0.5 * (sX**2 + sY**2))
        obj = float(sP.mean() + sP.max())
        if not math.isfinite(obj):            # rounding in a near-singular JᵀJ
            raise DegenerateDataError("layout does not determine the cameras")
    except DegenerateDataError:
        sX = sY = np.full(gx.shape, np.inf)
        obj = 1e6
    shortfall = np.clip(1.0 - min_gap / gap_px, 0.0, 1.0) if gap_px > 0 else 0.0 * min_gap
    obj += bias_weight * float(np.sqrt(np.mean(np.nan_to_num(bias)**2))) + _PENALTY * float(
        np.sum(~ok) + np.sum(shortfall))
    rods = sigma = None
    if with_tables:
        pts = layout_points(rig, P)
        rods = pd.DataFrame({**{c: pts[c] for c in pts.columns},
                             "gap_cam1_px": gap[0], "gap_cam2_px": gap[1], "min_gap_px": min_gap,
                             "occluded_cam1": occ[0], "occluded_cam2": occ[1],
                             "occluded": occ.any(axis=0), "bias_cam1_px": total[0],
                             "bias_cam2_px": total[1], "shadow_cam1_px": bias[0],
                             "shadow_cam2_px": bias[1], "ok": ok})
        sigma = pd.DataFrame({"X_w": gx, "Y_w": gy, "sigma_X": sX, "sigma_Y": sY})
    return LayoutScore(placement=P, rods=rods, sigma=sigma, objective=obj,
                       feasible=bool(ok.all()) and math.isfinite(obj))


@dataclass(frozen=True)
class PlanResult:
    """``placement`` (n, 2) mm, its ``score``, the zigzag's ``zigzag`` score, DE's ``nfev``."""

    placement: np.ndarray
    score: LayoutScore
    zigzag: LayoutScore
    nfev: int

    def comparison(self) -> pd.DataFrame:
        """One row per layout (planned, zigzag) with :meth:`LayoutScore.summary`."""
        return pd.DataFrame([{"layout": "planned", **self.score.summary()},
                             {"layout": "zigzag", **self.zigzag.summary()}])


def plan_layout(rig: PlanRig, n_translations: int | None = None, *, seed: int = 0,
                maxiter: int = 80, popsize: int = 8, **score_kw) -> PlanResult:
    """Propose n placements by differential evolution (scipy), seeded and deterministic.

    The unknowns are rod 0's (X_w, Y_w) of each translation, bounded so the
    whole target lies in the field; the zigzag is one member of the initial
    population, so the plan is never worse than it by the objective.
    ``score_kw`` go to :func:`score_layout`. With the default bias model the
    search reads the shadow bias from a :class:`calib.layout_bias.ShadowTable`
    (built once, ~3 s on the default rig; interpolation error <~ 0.02 px there)
    and the returned scores use the model itself.

    Raises
    ------
    RigError
        If no layout found satisfies the constraints (e.g. the rods cannot keep
        ``gap_px`` apart in this field).
    """
    n = rig.translations if n_translations is None else int(n_translations)
    if n < 2:
        raise RigError(f"need at least 2 translations, got {n}")
    (x_lo, x_hi), (y_lo, y_hi) = rig.field_mm
    x_max = x_hi - (rig.rods - 1) * rig.spacing_mm
    bounds = [(x_lo, x_max), (y_lo, y_hi)] * n
    zz = zigzag_placement(rig, n)
    search_kw = dict(score_kw)
    if score_kw.get("bias_fn", "model") == "model" and "bias_table" not in score_kw:
        search_kw["bias_table"] = ShadowTable(rig.cameras, rig.illumination, rig.rods,
                                              rig.spacing_mm, (x_lo, x_max), (y_lo, y_hi))
        # the table is within TABLE_TOL_PX of the model: search inside the bound by as much
        lim = score_kw.get("bias_limit_px", BIAS_BOUND_PX)
        search_kw["bias_limit_px"] = max(lim - TABLE_TOL_PX, 0.5 * lim)

    def f(v):
        return score_layout(rig, v, with_tables=False, **search_kw).objective

    rng = np.random.default_rng(seed)
    lo, hi = np.array(bounds).T
    init = lo + rng.random((popsize * 2 * n, 2 * n)) * (hi - lo)
    init[0] = zz.ravel()
    res = differential_evolution(f, bounds, init=init, seed=seed, maxiter=maxiter, tol=1e-8,
                                 polish=False, updating="immediate")
    best = score_layout(rig, res.x.reshape(n, 2), **score_kw)
    if not best.feasible:
        r = best.rods
        gap_bad = int((r.min_gap_px < score_kw.get("gap_px", 15.0)).sum())
        raise RigError(f"no layout of {n} translations of {rig.rods} rods satisfies the "
                       f"constraints in this field ({int((~r.ok).sum())} rods violate them: "
                       f"{gap_bad} closer than the gap (least {r.min_gap_px.min():.3g} px), "
                       f"{int(r.occluded.sum())} hidden, the rest over the bias bound)"
                       + (": the rods cannot fit the gap" if gap_bad else ""))
    return PlanResult(placement=best.placement, score=best,
                      zigzag=score_layout(rig, zz, **score_kw), nfev=int(res.nfev))


__all__ = ["BIAS_BOUND_PX", "DEFAULT_RIG", "LayoutScore", "PlanResult", "PlanRig", "TABLE_TOL_PX",
           "field_points", "layout_points",
           "plan_layout", "predicted_sigma", "read_rig", "rig_placement", "score_layout",
           "zigzag_placement"]
