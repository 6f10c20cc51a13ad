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

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from . import uncertainty as unc
from .defaults import PLAN_BIAS_BOUND_PX
from .errors import DegenerateDataError, RigError
from .layout_bias import row_bias
from .model import project
from .plan_rig import PlanRig, field_points, layout_points
from .rod_bias import predict_image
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
def predicted_sigma(cameras, X_cal, Y_cal, X_w, Y_w, sigma_px: float = 0.43):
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
    eX, eY = np.hypot(sX, dX), np.hypot(sY, dY)
    return {f"{stat}_{name}_{ax}_mm": float(f(v)) for name, (vx, vy) in
            (("sigma", (sX, sY)), ("error", (eX, eY)))
            for ax, v in (("X", vx), ("Y", vy)) for stat, f in (("mean", np.mean), ("max", np.max))}


def score_layout(rig: PlanRig, placement, *, sigma_px: float = 0.43, gap_px: float = 15.0,
                 bias_fn="model", bias_limit_px: float = BIAS_BOUND_PX, bias_weight: float = 1.0,
                 bias_table=None, lone_table=None, reference: dict | None = None, grid=(11, 9),
                 field: FieldGrid | None = None, with_tables: bool = True) -> LayoutScore:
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
    bias_table, lone_table : ShadowTable, LoneTable, optional
        Used instead of the model for the shadow bias and the lone-rod bias (the search).
    reference : dict, optional
        Another layout's ``figures``: each of :data:`REFERENCE_FIGURES` above it is
        penalised by ``_REF_PENALTY`` per unit of relative excess.
    grid : (int, int)
        Field points for σ.
    field : FieldGrid, optional
        :func:`field_grid` of ``grid``, when already computed (the search).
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
        occ[k] = occluded_rods(cam, X.reshape(n, m), Y.reshape(n, m), rig.rod_diameter_mm).ravel()
    total = np.full((2, n * m), np.nan)
    model = isinstance(bias_fn, str)
    if model and bias_fn != "model":
        raise ValueError(f"bias_fn must be 'model', a callable or None, got {bias_fn!r}")
    if model and rig.illumination is None:
        raise RigError("rig: the bias model needs the rig's [[lasers]]")
    if field is None:
        field = field_grid(rig, grid, biased=model)
    gx, gy = field.X_w, field.Y_w
    if bias_table is not None:
        bias = bias_table.rows(P)
        total = lone_table(X, Y) + bias if lone_table is not None else total
    elif model:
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
    try:
        with np.errstate(invalid="ignore"):
            sig, shift = unc.calibration_errors(
                rig.cameras, X, Y, gx, gy, sigma_px, None if bias_fn is None else total,
                field.bias_px if model else None, jacobians=field.jacobians)
        (sX, sY), (dX, dY) = sig.T, shift.T
        figs = _figures(sX, sY, dX, dY)
        obj = float(np.mean(_sigma_p(sX, sY)) + np.max(_sigma_p(sX, sY)) + bias_weight * (
            np.mean(_sigma_p(np.hypot(sX, dX), np.hypot(sY, dY)))
            + np.max(_sigma_p(np.hypot(sX, dX), np.hypot(sY, dY)))))
        if not math.isfinite(obj):            # rounding in a near-singular JᵀJ
            raise DegenerateDataError("layout does not determine the cameras")
    except DegenerateDataError:
        sX = sY = dX = dY = np.full(gx.shape, np.inf)
        figs = dict.fromkeys(REFERENCE_FIGURES, math.inf)
        obj = 1e6
    shortfall = np.clip(1.0 - min_gap / gap_px, 0.0, 1.0) if gap_px > 0 else 0.0 * min_gap
    obj += _PENALTY * float(np.sum(~ok) + np.sum(shortfall))
    if reference is not None:
        obj += _REF_PENALTY * sum(max(0.0, figs[k] / reference[k] - 1.0) for k in REFERENCE_FIGURES)
    rods = sigma = None
    if with_tables:
        pts = layout_points(rig, P)
        rods = pd.DataFrame({**{c: pts[c] for c in pts.columns},
                             "gap_cam1_px": gap[0], "gap_cam2_px": gap[1], "min_gap_px": min_gap,
                             "occluded_cam1": occ[0], "occluded_cam2": occ[1],
                             "occluded": occ.any(axis=0), "bias_cam1_px": total[0],
                             "bias_cam2_px": total[1], "shadow_cam1_px": bias[0],
                             "shadow_cam2_px": bias[1], "ok": ok})
        sigma = pd.DataFrame({"X_w": gx, "Y_w": gy, "sigma_X": sX, "sigma_Y": sY,
                              "bias_X": dX, "bias_Y": dY,
                              "error_X": np.hypot(sX, dX), "error_Y": np.hypot(sY, dY)})
    return LayoutScore(placement=P, rods=rods, sigma=sigma, objective=obj,
                       feasible=bool(ok.all()) and math.isfinite(obj), figures=figs)


def _sigma_p(a, b):
    return np.sqrt(0.5 * (a**2 + b**2))


def lone_bias(rig: PlanRig, X_w, Y_w) -> np.ndarray:
    """Predicted detected-centre bias of a lone rod at each point (the measured object),
    shape (2, N) px (:func:`calib.rod_bias.predict_image`; NaN counts as 0)."""
    return np.array([[np.nan_to_num(predict_image(cam, [x], [y], rig.illumination).bias_px[0])
                      for x, y in zip(np.ravel(X_w), np.ravel(Y_w))] for cam in rig.cameras])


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
           "lone_bias", "predicted_rms", "predicted_sigma", "score_layout"]
