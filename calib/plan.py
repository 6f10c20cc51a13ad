"""Target-layout planner: where to put the rods so that the calibrated rig measures best.

SYNOPSIS::

    from calib.plan import score_layout, plan_layout
    from calib.plan_rig import read_rig, zigzag_placement
    rig = read_rig()                                  # scenes/default.toml (+ a user rig file)
    zz = score_layout(rig, zigzag_placement(rig))     # constraints per rod, predicted error
    res = plan_layout(rig, seed=0)                    # differential evolution, deterministic
    res.placement                       # (n, 2): rod 0's (X_w, Y_w) per translation, mm
    print(res.comparison())             # planned vs the zigzag: mean and worst σ and error
    res.worse_than_reference()          # [] when no predicted figure is worse

How a layout is scored (constraints per rod, the objective): :mod:`calib.layout_score`.
The search minimises that objective by scipy's differential evolution from a few
seeded starts (run in parallel processes; the result does not depend on how many),
each polished by Nelder–Mead, with the bias read from tables
(:class:`calib.layout_bias.ShadowTable`, :class:`~calib.layout_bias.LoneTable`); the
plan and the reference it is compared with are scored with the model itself.

Frames and units: ``docs/conventions.md``; rig file keys: ``docs/rig.md``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import differential_evolution, minimize

from .defaults import PLAN_GAP_PX
from .errors import InputError, RigError
from .layout_bias import LoneTable, ShadowTable
from .layout_score import (
    BIAS_BOUND_PX,
    REFERENCE_FIGURES,
    FieldGrid,
    LayoutScore,
    field_grid,
    lone_bias,
    predicted_sigma,
    score_batch,
    score_layout,
)
from .plan_rig import (
    DEFAULT_RIG,
    PlanRig,
    field_points,
    layout_points,
    read_rig,
    rig_placement,
    zigzag_placement,
)
from .workers import process_pool

#: The search holds a plan to this fraction of the reference's figures, so that the
#: tables' interpolation error does not leave the exactly scored plan a hair above them.
_REF_MARGIN = 0.995
#: Margin of the search's bias bound for the interpolation error of the ShadowTable, px
#: (measured <~ 0.013 px on the default rig, tests/test_plan.py).
TABLE_TOL_PX = 0.03


@dataclass(frozen=True)
class PlanResult:
    """``placement`` (n, 2) mm, its ``score``, the ``reference`` layout's score (named
    ``reference_name``), whether the search was ``held`` to it, and DE's ``nfev``."""

    placement: np.ndarray
    score: LayoutScore
    reference: LayoutScore
    reference_name: str
    held: bool
    nfev: int

    def comparison(self, name: str = "planned") -> pd.DataFrame:
        """One row per layout (``name``, the reference) with :meth:`LayoutScore.summary`."""
        return pd.DataFrame([{"layout": name, **self.score.summary()},
                             {"layout": self.reference_name, **self.reference.summary()}])

    def worse_than_reference(self) -> list[str]:
        """The :data:`REFERENCE_FIGURES` in which the plan is worse than the reference."""
        return [k for k, r in self.score.versus(self.reference.figures).items() if r > 1.0]


class _Objective:
    """The search's objective over a population: ``f(x (2n, S)) -> (S,)`` (DE's vectorised
    form), or ``f(x (2n,)) -> float``. Picklable for the worker processes."""

    def __init__(self, rig, n, search_kw):
        self.rig, self.n, self.kw = rig, n, dict(search_kw)

    def __call__(self, x):
        x = np.asarray(x, dtype=float)
        V = x.T.reshape(-1, self.n, 2) if x.ndim == 2 else x.reshape(1, self.n, 2)
        bias_fn = self.kw.get("bias_fn", "model")
        if callable(bias_fn):                          # a user's model: one layout at a time
            kw = {k: v for k, v in self.kw.items() if k not in ("bias_table", "lone_table")}
            out = np.array([score_layout(self.rig, P, with_tables=False, **kw).objective
                            for P in V])
        else:
            kw = {k: v for k, v in self.kw.items() if k not in ("bias_fn", "grid")}
            kw.setdefault("bias_table", None)
            kw.setdefault("lone_table", None)
            out = score_batch(self.rig, V, **kw)
        return out if x.ndim == 2 else float(out[0])


def _search(job):
    """One start: differential evolution, then a Nelder–Mead polish. -> (x, f(x), nfev)."""
    f, bounds, init, seed, maxiter, polish_fev = job
    res = differential_evolution(f, bounds, init=init, seed=np.random.default_rng(seed),
                                 maxiter=maxiter, tol=1e-8, polish=False, updating="deferred",
                                 vectorized=True)
    x, fx, nfev = res.x, float(res.fun), (res.nit + 1) * len(init)   # res.nfev counts calls
    if polish_fev > 0:     # DE ends near, not at, a corner of the penalised landscape
        x, fx, nfev = _polish(f, x, fx, bounds, polish_fev, nfev)
    return x, fx, nfev


def _polish(f, x, fx, bounds, maxfev, nfev):
    pol = minimize(f, x, method="Nelder-Mead", bounds=bounds,
                   options={"maxfev": maxfev, "xatol": 0.05, "fatol": 1e-6})
    if pol.fun <= fx:
        return pol.x, float(pol.fun), nfev + pol.nfev
    return x, fx, nfev + pol.nfev


def plan_layout(rig: PlanRig, n_translations: int | None = None, *, seed: int = 0,
                maxiter: int = 500, popsize: int = 8, polish_fev: int = 1000, starts: int = 2,
                workers: int | None = None, reference="zigzag", hold: bool = True,
                **score_kw) -> PlanResult:
    """Propose n placements by differential evolution (scipy), seeded and deterministic.

    The unknowns are rod 0's (X_w, Y_w) of each translation, bounded so the
    whole target lies in the field. ``reference`` (``"zigzag"`` or a placement
    (k, 2) mm) is the layout the plan is compared with; with ``hold`` the search
    is also penalised for each figure in which it is worse than the reference
    (:data:`REFERENCE_FIGURES`; after the per-rod constraints, which come first).
    ``starts`` searches (DE with ``maxiter`` generations of ``popsize × 2n``, then up
    to ``polish_fev`` Nelder–Mead evaluations), each seeded by ``[seed, i]`` and with
    the zigzag and the reference in its initial population, run in ``workers``
    processes (default: one per start, at most one per core; the result does not
    depend on it); the best is returned. ``score_kw`` go to :func:`score_layout`.
    With the default bias model the search reads the bias from a
    :class:`calib.layout_bias.ShadowTable` and a :class:`calib.layout_bias.LoneTable`
    (built once, ~5 s on the default rig; interpolation error <~ 0.02 px) and the
    returned scores use the model itself.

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
    ref, ref_name = _reference(reference, zz)
    workers = min(starts, os.cpu_count() or 1) if workers is None else int(workers)
    search_kw = _search_kw(rig, score_kw, workers, (x_lo, x_max))
    # the plan and the reference are scored with the model itself, on the search's field
    exact_kw = {**{k: v for k, v in score_kw.items() if k != "reference"},
                "field": search_kw["field"]}
    ref_score = score_layout(rig, ref, **exact_kw)
    if hold:
        search_kw["reference"] = {k: _REF_MARGIN * v for k, v in ref_score.figures.items()}
    f = _Objective(rig, n, search_kw)
    found = _run_starts(f, bounds, zz, ref, seed=seed, starts=starts, popsize=popsize,
                        maxiter=maxiter, polish_fev=polish_fev, workers=workers)
    x, fx, _ = min(found, key=lambda r: r[1])       # first of equals: deterministic
    nfev = sum(r[2] for r in found)
    best = score_layout(rig, x.reshape(n, 2), **exact_kw)
    for _ in range(2):     # the tables put a rod a hair over the bound: search inside it
        if best.feasible or "bias_table" not in search_kw or best.rods.min_gap_px.min() < \
                _gap_px(score_kw) or best.rods.occluded.any():
            break
        search_kw["bias_limit_px"] -= TABLE_TOL_PX
        f = _Objective(rig, n, search_kw)
        x, _, nfev = _polish(f, x, f(x), bounds, max(polish_fev, 500), nfev)
        best = score_layout(rig, x.reshape(n, 2), **exact_kw)
    if not best.feasible:
        raise _infeasible(best, n, rig.rods, _gap_px(score_kw))
    return PlanResult(placement=best.placement, score=best,
                      reference=ref_score, reference_name=ref_name,
                      held=hold, nfev=int(nfev))


def _gap_px(score_kw) -> float:
    """The least image distance between two rods the plan asks for, px."""
    return score_kw.get("gap_px", PLAN_GAP_PX)


def _reference(reference, zigzag):
    """``(placement (k, 2) mm, name)`` of the layout the plan is compared with."""
    if isinstance(reference, str):
        if reference != "zigzag":
            raise InputError(f"reference must be 'zigzag' or a placement, got {reference!r}")
        return zigzag, "zigzag"
    return np.asarray(reference, dtype=float).reshape(-1, 2), "reference"


def _search_kw(rig: PlanRig, score_kw: dict, workers: int, x_range) -> dict:
    """The search's scoring options: with the bias model, its tables (built once) and a
    bound inside the model's by the tables' error; the field grid of the scores."""
    search_kw = dict(score_kw)
    (x_lo, x_hi), (y_lo, y_hi) = rig.field_mm
    model = score_kw.get("bias_fn", "model") == "model"
    if model:
        search_kw["bias_table"] = ShadowTable(rig.cameras, rig.illumination, rig.rods,
                                              rig.spacing_mm, x_range, (y_lo, y_hi),
                                              workers=workers)
        search_kw["lone_table"] = LoneTable(rig.cameras, rig.illumination, (x_lo, x_hi),
                                            (y_lo, y_hi))
        # the table is within TABLE_TOL_PX of the model: search inside the bound by as much
        lim = score_kw.get("bias_limit_px", BIAS_BOUND_PX)
        search_kw["bias_limit_px"] = max(lim - TABLE_TOL_PX, 0.5 * lim)
    if "field" not in score_kw:
        search_kw["field"] = field_grid(rig, score_kw.get("grid", (11, 9)), biased=model)
    return search_kw


def _run_starts(f, bounds, zigzag, ref, *, seed, starts, popsize, maxiter, polish_fev,
                workers) -> list:
    """``[(x, f(x), nfev)]`` of ``starts`` seeded searches, in ``workers`` processes; each
    initial population holds the zigzag and (same shape) the reference."""
    lo, hi = np.array(bounds).T
    n2 = len(bounds)
    jobs = []
    for i in range(starts):
        rng = np.random.default_rng([seed, i])
        init = lo + rng.random((popsize * n2, n2)) * (hi - lo)
        init[0] = zigzag.ravel()
        if ref.shape == zigzag.shape:
            init[1] = np.clip(ref.ravel(), lo, hi)
        jobs.append((f, bounds, init, [seed, i], maxiter, polish_fev))
    if workers > 1 and starts > 1:
        with process_pool(workers) as pool:     # workers end with this process
            return list(pool.map(_search, jobs))
    return [_search(j) for j in jobs]


def _infeasible(best: LayoutScore, n: int, rods: int, gap_px: float) -> RigError:
    r = best.rods
    gap_bad = int((r.min_gap_px < gap_px).sum())
    return RigError(f"no layout of {n} translations of {rods} rods satisfies the "
                    f"constraints in this field ({int((~r.ok).sum())} rods violate them: "
                    f"{gap_bad} closer than the gap (least {r.min_gap_px.min():.3g} px), "
                    f"{int(r.occluded.sum())} hidden, the rest over the bias bound)"
                    + (": the rods cannot fit the gap" if gap_bad else ""))


__all__ = ["BIAS_BOUND_PX", "DEFAULT_RIG", "REFERENCE_FIGURES", "TABLE_TOL_PX", "FieldGrid",
           "LayoutScore", "PlanResult", "PlanRig", "field_grid", "field_points", "layout_points",
           "lone_bias", "plan_layout", "predicted_sigma", "read_rig", "rig_placement",
           "score_layout", "zigzag_placement"]
