"""Scoring a target layout: per-rod constraints and the predicted error over the field.

SYNOPSIS::

    from calib.layout_score import score_layout
    from calib.plan_rig import read_rig, zigzag_placement
    rig = read_rig()                                  # scenes/default.toml (+ a user rig file)
    sc = score_layout(rig, zigzag_placement(rig))     # constraints per rod, predicted error
    sc.rods                              # per rod: gaps, occlusion, bias, ok
    sc.sigma                             # per field point: σ, bias, error, mm
    sc.figures                           # mean and worst σ and error, X and Y, mm

A layout is n placements of the straight target (rods along +X_w, ``spacing_mm``
apart; ``calib.synthetic.target_points``), given by rod 0's (X_w, Y_w) each.
It is scored on the approximate cameras of the rig:

* **Constraints, per rod**: within its translation, its image is at least
  ``gap_px`` from every other rod's in both cameras; no nearer rod hides it
  (:func:`calib.rod_matching.occluded_rods`); the neighbour part of its predicted
  detected-centre bias (the lit-arc shadow, :mod:`calib.layout_bias` over
  :mod:`calib.rod_bias`, with the rig's lasers and rod diameter) is at most
  ``bias_limit_px`` in both cameras.
* **Objective**: the predicted error of points measured over the field (an
  ``nx × ny`` grid), for both ways the rig may be used:

  - *corrected* (the detection bias removed, :mod:`calib.bias_correction`): the
    random part alone, the Cramér–Rao bound ``C_k = σ² (JᵀJ)⁻¹`` of each camera on
    the layout's points (Eq. 14) propagated by
    :func:`calib.uncertainty.point_covariance` (calibration part, ``sigma_px = 0``
    on the measured pair): ``σ_X, σ_Y``;
  - *uncorrected*: that σ and, in quadrature, the systematic error the predicted
    detected-centre bias of the calibration rods causes
    (:func:`calib.uncertainty.propagate_bias`, with the lone-rod bias of the
    measured point itself): ``e_X = √(σ_X² + δX²)``, ``e_Y`` alike.

  Minimised: mean plus worst over the grid of ``σ_P = √((σ_X² + σ_Y²) / 2)``, plus
  ``bias_weight`` times mean plus worst of ``e_P`` (likewise), plus a penalty per
  violated constraint, plus (with a ``reference`` layout) a penalty per unit of
  relative excess of any of the eight figures (mean and worst, X and Y, both arms)
  over the reference's. The search (:func:`calib.plan.plan_layout`) evaluates the bias from
  tables (:class:`calib.layout_bias.ShadowTable`, :class:`~calib.layout_bias.LoneTable`);
  every reported score uses the model itself.

Frames and units: ``docs/conventions.md``; rig file keys: ``docs/rig.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from . import uncertainty as unc
from .defaults import DEFAULT_SIGMA_PX, PLAN_BIAS_BOUND_PX, PLAN_GAP_PX
from .errors import InputError, RigError
from .layout_bias import alone_bias, row_bias
from .model import project
from .plan_rig import PlanRig, field_points, layout_points
from .rod_matching import occluded_rods

#: Objective added per violating rod, and as much per unit of gap shortfall: far above
#: any feasible objective (a few mm), so the per-rod constraints come first.
_PENALTY = 1000.0
#: Objective added per unit of relative excess of a figure over the reference layout's:
#: 1 % over costs 10, more than the objective itself and a hundredth of a violating rod,
#: so the reference comes second.
_REF_PENALTY = 1000.0
#: The figures of :meth:`LayoutScore.summary` a planned layout is held to against a
#: reference: mean and worst σ (corrected arm) and e (uncorrected arm), X and Y, mm.
REFERENCE_FIGURES = ("mean_sigma_X_mm", "max_sigma_X_mm", "mean_sigma_Y_mm", "max_sigma_Y_mm",
                     "mean_error_X_mm", "max_error_X_mm", "mean_error_Y_mm", "max_error_Y_mm")
#: Default bound on a rod's predicted shadow bias, px. Twice the Monte Carlo floor of
#: a detected centre (0.05 px RMS at 256 spp, docs/rendering.md): a shadow bias below it
#: hides in the detection's own scatter, one above it is a systematic error that shows
#: through. On the default rig it rules out the band of rows the far laser grazes
#: (Y_w <~ -370 mm for the 10 mm rods) while leaving the rest of the field open.
BIAS_BOUND_PX = PLAN_BIAS_BOUND_PX


def predicted_sigma(cameras, X_cal, Y_cal, X_w, Y_w, sigma_px: float = DEFAULT_SIGMA_PX):
    """Predicted 1σ (σ_X, σ_Y) mm of points measured at ``(X_w, Y_w)`` after calibrating on
    ``(X_cal, Y_cal)`` with i.i.d. pixel noise ``sigma_px`` (Cramér–Rao bound, Eq. 14).

    Raises
    ------
    DegenerateDataError
        If the calibration points do not determine a camera.
    """
    sigma, _ = unc.calibration_errors(cameras, X_cal, Y_cal, X_w, Y_w, sigma_px)
    return sigma[:, 0], sigma[:, 1]


@dataclass(frozen=True)
class LayoutScore:
    """Score of one layout: ``rods`` (per-rod constraints), ``sigma`` (field σ and error),
    summaries.

    ``rods`` and ``sigma`` are None when scored ``with_tables=False`` (inside the search);
    ``figures`` (:data:`REFERENCE_FIGURES`, mm) are always there.
    """

    placement: np.ndarray
    rods: pd.DataFrame
    sigma: pd.DataFrame
    objective: float
    feasible: bool
    figures: dict

    def summary(self) -> dict:
        shadow = self.rods[["shadow_cam1_px", "shadow_cam2_px"]].to_numpy()
        return {**self.figures,
                "min_gap_px": float(self.rods.min_gap_px.min()),
                "max_abs_shadow_px": float(np.nanmax(np.abs(shadow))),
                "rms_shadow_px": float(np.sqrt(np.nanmean(shadow**2))),
                "occluded_rods": int(self.rods.occluded.sum()),
                "violations": int((~self.rods.ok).sum()), "objective": self.objective}

    def versus(self, reference: dict) -> dict:
        """Each of :data:`REFERENCE_FIGURES` over the reference's (``figures``): ratio."""
        return {k: self.figures[k] / reference[k] for k in REFERENCE_FIGURES}


@dataclass(frozen=True)
class FieldGrid:
    """The field points a layout is scored on, and what does not depend on the layout:
    ``X_w, Y_w`` (N,) mm, their :func:`calib.uncertainty.point_jacobians`, and the
    lone-rod bias of a rod measured there, ``bias_px`` (2, N) px (None: unbiased)."""

    X_w: np.ndarray
    Y_w: np.ndarray
    jacobians: tuple
    bias_px: np.ndarray | None


def field_grid(rig: PlanRig, grid=(11, 9), biased: bool = True) -> FieldGrid:
    """The ``nx × ny`` :class:`FieldGrid` of the rig's field (:func:`calib.plan_rig.field_points`);
    ``biased``: with the lone-rod bias of the model (:func:`lone_bias`)."""
    gx, gy = field_points(rig, *grid)
    return FieldGrid(gx, gy, tuple(unc.point_jacobians(rig.cameras, gx, gy)),
                     lone_bias(rig, gx, gy) if biased else None)


def _figures(sX, sY, dX, dY) -> dict:
    """The :data:`REFERENCE_FIGURES` of field errors shaped (S, N): each (S,), mm."""
    eX, eY = np.hypot(sX, dX), np.hypot(sY, dY)
    return {f"{stat}_{name}_{ax}_mm": f(v, axis=-1) for name, (vx, vy) in
            (("sigma", (sX, sY)), ("error", (eX, eY)))
            for ax, v in (("X", vx), ("Y", vy)) for stat, f in (("mean", np.mean), ("max", np.max))}


def _rods(rig: PlanRig, P):
    """Rods of S layouts P (S, n, 2): X, Y (S, N) mm; gap (S, 2, N) px; occluded (S, 2, N)."""
    S, n, m = P.shape[0], P.shape[1], rig.rods
    X = (P[..., :1] + np.arange(m) * rig.spacing_mm).reshape(S, n * m)
    Y = np.repeat(P[..., 1], m, axis=-1)
    gap = np.empty((S, 2, n * m))
    occ = np.empty((S, 2, n * m), bool)
    eye = np.where(np.eye(m, dtype=bool), np.inf, 0.0)
    for k, cam in enumerate(rig.cameras):
        u = project(cam, X, Y).reshape(S, n, m)
        g = np.nan_to_num((np.abs(u[..., :, None] - u[..., None, :]) + eye).min(axis=-1),
                          nan=-np.inf)
        g[~((u > -0.5) & (u < cam.width_px - 0.5))] = -np.inf
        gap[:, k] = g.reshape(S, -1)
        occ[:, k] = occluded_rods(cam, X.reshape(S, n, m), Y.reshape(S, n, m),
                                  rig.rod_diameter_mm).reshape(S, -1)
    return X, Y, gap, occ


def _objective(rig, X, Y, gap, occ, shadow, total, field: FieldGrid, *, sigma_px, gap_px,
               bias_limit_px, bias_weight, reference, field_biased):
    """The constraints and the objective of S layouts at once (see the module docstring)."""
    min_gap = gap.min(axis=1)                                         # (S, N)
    with np.errstate(invalid="ignore"):      # NaN: the model finds no spot, a violation
        ok = (min_gap >= gap_px) & ~occ.any(axis=1) & (np.abs(shadow).max(axis=1) <= bias_limit_px)
        sig, shift = unc.calibration_errors(
            rig.cameras, X, Y, field.X_w, field.Y_w, sigma_px, total,
            field.bias_px if field_biased else None, jacobians=field.jacobians, degenerate="nan")
        sX, sY, dX, dY = sig[..., 0], sig[..., 1], shift[..., 0], shift[..., 1]
        figs = _figures(sX, sY, dX, dY)
        sP, eP = _sigma_p(sX, sY), _sigma_p(np.hypot(sX, dX), np.hypot(sY, dY))
        obj = sP.mean(axis=-1) + sP.max(axis=-1) + bias_weight * (eP.mean(axis=-1)
                                                                 + eP.max(axis=-1))
    bad = ~np.isfinite(obj)                  # not determined, or rounding in a near-singular JᵀJ
    obj[bad] = 1e6
    for v in figs.values():
        v[bad] = np.inf
    sig[bad] = shift[bad] = np.inf
    shortfall = (np.clip(1.0 - min_gap / gap_px, 0.0, 1.0) if gap_px > 0
                 else np.zeros_like(min_gap))
    obj = obj + _PENALTY * ((~ok).sum(axis=-1) + shortfall.sum(axis=-1))
    if reference is not None:
        obj = obj + _REF_PENALTY * sum(np.maximum(0.0, figs[k] / reference[k] - 1.0)
                                       for k in REFERENCE_FIGURES)
    return ok, min_gap, sig, shift, figs, obj


def score_batch(rig: PlanRig, placements, *, bias_table, lone_table, field: FieldGrid,
                sigma_px: float = DEFAULT_SIGMA_PX, gap_px: float = PLAN_GAP_PX,
                bias_limit_px: float = BIAS_BOUND_PX, bias_weight: float = 1.0,
                reference: dict | None = None) -> np.ndarray:
    """The objective of many layouts at once, the bias from the tables (the search).

    ``placements``: (S, n, 2) mm; ``bias_table``, ``lone_table``: a
    :class:`calib.layout_bias.ShadowTable` and :class:`~calib.layout_bias.LoneTable` (both
    None: no bias counted); ``field``: :func:`field_grid`. Other arguments as
    :func:`score_layout`, whose ``objective`` this is, but for the tables' interpolation.
    Returns (S,).
    """
    P = np.asarray(placements, dtype=float)
    X, Y, gap, occ = _rods(rig, P)
    if bias_table is None:
        shadow, total = np.zeros((P.shape[0], 2, X.shape[1])), None
    else:
        shadow = bias_table.rows(P.reshape(-1, 2)).reshape(2, P.shape[0], -1).transpose(1, 0, 2)
        total = lone_table(X.ravel(), Y.ravel()).reshape(2, *X.shape).transpose(1, 0, 2) + shadow
    return _objective(rig, X, Y, gap, occ, shadow, total, field, sigma_px=sigma_px,
                      gap_px=gap_px, bias_limit_px=bias_limit_px, bias_weight=bias_weight,
                      reference=reference, field_biased=bias_table is not None)[-1]


def score_layout(rig: PlanRig, placement, *, sigma_px: float = DEFAULT_SIGMA_PX,
                 gap_px: float = PLAN_GAP_PX,
                 bias_fn="model", bias_limit_px: float = BIAS_BOUND_PX, bias_weight: float = 1.0,
                 reference: dict | None = None, grid=(11, 9), field: FieldGrid | None = None,
                 with_tables: bool = True) -> LayoutScore:
    """Constraints per rod and the predicted field uncertainty and error of a layout.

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
        ``rig.illumination``; the shadow (neighbour) part is constrained, the total
        (and the lone-rod bias of each field point) propagates into the uncorrected
        error. A callable ``bias_fn(cameras, lasers, rod_diameter_mm, X_w (rods,),
        Y_w (rods,)) -> ndarray (2, rods)`` (px) is taken as the shadow bias and the
        total of one translation, field points unbiased. None: no bias counted.
    bias_limit_px : float
        Largest accepted |shadow bias| per rod in either camera, px
        (:data:`BIAS_BOUND_PX`).
    bias_weight : float
        Weight of the uncorrected arm's error (mean plus worst ``e_P``) in the
        objective, against the corrected arm's σ (weight 1).
    reference : dict, optional
        Another layout's ``figures``: each of :data:`REFERENCE_FIGURES` above it is
        penalised by ``_REF_PENALTY`` per unit of relative excess.
    grid : (int, int)
        Field points for σ.
    field : FieldGrid, optional
        :func:`field_grid` of ``grid``, when already computed.
    with_tables : bool
        Build ``rods`` and ``sigma`` (DataFrames).
    """
    P = np.asarray(placement, dtype=float).reshape(1, -1, 2)
    n, m = P.shape[1], rig.rods
    model = isinstance(bias_fn, str)
    if model and bias_fn != "model":
        raise InputError(f"bias_fn must be 'model', a callable or None, got {bias_fn!r}")
    if model and rig.illumination is None:
        raise RigError("rig: the bias model needs the rig's [[lasers]]")
    field = field_grid(rig, grid, biased=model) if field is None else field
    X, Y, gap, occ = _rods(rig, P)
    shadow = np.zeros((1, 2, n * m))
    total = None if bias_fn is None else np.full((1, 2, n * m), np.nan)
    for j in range(n):
        sl = slice(j * m, (j + 1) * m)
        if model:
            total[0, :, sl], shadow[0, :, sl] = row_bias(rig.cameras, rig.illumination,
                                                         X[0, sl], Y[0, sl])
        elif bias_fn is not None:
            shadow[0, :, sl] = np.asarray(bias_fn(rig.cameras, rig.lasers, rig.rod_diameter_mm,
                                                  X[0, sl], Y[0, sl]), dtype=float).reshape(2, m)
            total[0, :, sl] = shadow[0, :, sl]
    ok, min_gap, sig, shift, figs, obj = _objective(
        rig, X, Y, gap, occ, shadow, total, field, sigma_px=sigma_px, gap_px=gap_px,
        bias_limit_px=bias_limit_px, bias_weight=bias_weight, reference=reference,
        field_biased=model)
    ok, min_gap, sig, shift, gap, occ, shadow = ok[0], min_gap[0], sig[0], shift[0], gap[0], \
        occ[0], shadow[0]
    total = np.full((2, n * m), np.nan) if total is None else total[0]
    figs = {k: float(v[0]) for k, v in figs.items()}
    obj = float(obj[0])
    rods = sigma = None
    if with_tables:
        pts = layout_points(rig, P[0])
        rods = pd.DataFrame({**{c: pts[c] for c in pts.columns},
                             "gap_cam1_px": gap[0], "gap_cam2_px": gap[1], "min_gap_px": min_gap,
                             "occluded_cam1": occ[0], "occluded_cam2": occ[1],
                             "occluded": occ.any(axis=0), "bias_cam1_px": total[0],
                             "bias_cam2_px": total[1], "shadow_cam1_px": shadow[0],
                             "shadow_cam2_px": shadow[1], "ok": ok})
        (sX, sY), (dX, dY) = sig.T, shift.T
        sigma = pd.DataFrame({"X_w": field.X_w, "Y_w": field.Y_w, "sigma_X": sX, "sigma_Y": sY,
                              "bias_X": dX, "bias_Y": dY,
                              "error_X": np.hypot(sX, dX), "error_Y": np.hypot(sY, dY)})
    return LayoutScore(placement=P[0], rods=rods, sigma=sigma, objective=obj,
                       feasible=bool(ok.all()) and obj < 1e6, figures=figs)


def _sigma_p(a, b):
    return np.sqrt(0.5 * (a**2 + b**2))


def lone_bias(rig: PlanRig, X_w, Y_w) -> np.ndarray:
    """Predicted detected-centre bias of a lone rod at each point (the measured object),
    shape (2, N) px (:func:`calib.layout_bias.alone_bias`; NaN counts as 0)."""
    return np.array([np.nan_to_num(alone_bias(cam, X_w, Y_w, rig.illumination))
                     for cam in rig.cameras]).reshape(len(rig.cameras), np.size(X_w))


def predicted_rms(rig: PlanRig, placement, X_w, Y_w, sigma_px: float) -> dict:
    """Predicted RMS error over measured points of a rig calibrated on a layout, both arms.

    What Table 2 reports, predicted: each point is measured from a pair with i.i.d.
    pixel noise ``sigma_px`` after calibrating on the layout's rods with the same noise.
    *Corrected*: the random part alone, calibration (:func:`predicted_sigma`) and
    measured pair (:func:`calib.uncertainty.point_covariance`) in quadrature.
    *Uncorrected*: plus the systematic error of the model's detection bias
    (:func:`calib.uncertainty.propagate_bias`: the calibration rods' total bias, and the
    lone-rod bias of the measured rod itself).

    Parameters
    ----------
    rig : PlanRig
        With ``illumination`` (the bias model needs the lasers).
    placement : array-like, shape (n, 2)
        Rod 0's (X_w, Y_w) per translation, mm.
    X_w, Y_w : array-like, shape (N,)
        The measured points, mm (e.g. Table 2's 21).
    sigma_px : float
        Pixel noise of every observation, px.

    Returns
    -------
    dict
        ``corrected_X_mm, corrected_Y_mm, uncorrected_X_mm, uncorrected_Y_mm``: RMS over
        the points of the predicted error (random: its expectation, √mean σ²).
    """
    if rig.illumination is None:
        raise RigError("rig: the bias model needs the rig's [[lasers]]")
    pts = layout_points(rig, placement)
    X, Y = pts.X_w.to_numpy(), pts.Y_w.to_numpy()
    m = rig.rods
    total = np.concatenate([row_bias(rig.cameras, rig.illumination, X[j:j + m], Y[j:j + m])[0]
                            for j in range(0, X.size, m)], axis=1)
    X_w, Y_w = np.ravel(X_w).astype(float), np.ravel(Y_w).astype(float)
    sig, shift = unc.calibration_errors(rig.cameras, X, Y, X_w, Y_w, sigma_px, total,
                                        lone_bias(rig, X_w, Y_w))
    meas = np.column_stack(unc.sigma_xy(unc.point_covariance(rig.cameras, (None, None), X_w, Y_w,
                                                             sigma_px=sigma_px)))
    corr = np.sqrt(np.mean(sig**2 + meas**2, axis=0))
    unc_ = np.sqrt(np.mean(sig**2 + meas**2 + shift**2, axis=0))
    return {"corrected_X_mm": float(corr[0]), "corrected_Y_mm": float(corr[1]),
            "uncorrected_X_mm": float(unc_[0]), "uncorrected_Y_mm": float(unc_[1])}


__all__ = ["BIAS_BOUND_PX", "REFERENCE_FIGURES", "FieldGrid", "LayoutScore", "field_grid",
           "lone_bias", "predicted_rms", "predicted_sigma", "score_batch", "score_layout"]
