"""The paper's numbers, explained or refuted: which error sources reproduce Tables 1 and 2.

SYNOPSIS::

    from calib.rig import load_rig
    from experiments import paper_fit as pf
    cfg = pf.load_config("experiments/paper_fit.toml")
    rig = load_rig(cfg["rig"])
    design = pf.run(rig, pf.design(cfg), trials=cfg["trials"], seed=cfg["seed"])
    coef = pf.surrogate(design, cfg)            # E[F^2] = b + sum_k c_k s_k^2, per figure
    best = pf.fit(coef)                         # the levels s_k that best give the paper's six
    check = pf.run(rig, [("best", best["levels"])], trials=cfg["verify_trials"], ...)

    # linescan report experiments/paper_fit.toml   -> reports/paper_fit.{md,png}

**Figures** (:data:`PAPER`): Table 1's reprojection RMS per camera of wang2022 (0.3968,
0.3991 px, :data:`calib.synthetic.TABLE1_RMS_PX`) and Table 2's RMS over the 21 test points
*against the map* (the only one the paper can measure: :data:`calib.synthetic.
TABLE2_PAPER_SUMMARY`) per axis of both methods: six figures.

**Free levels** (:data:`FREE`): the pixel noise σ (i.i.d. N(0, σ²) px on every observation
and test pair) and three placement tolerances of ``[tolerances]`` (:mod:`calib.tolerances`):
``rod_position_mm`` (each rod of each translation), ``map_placement_mm`` (the whole target,
once per translation; on ma2014's protocol every translation is one rod, so for it the two
add in quadrature) and ``test_placement_mm`` (each Table 2 rod; it moves only the figures
against the map). Every other tolerance is held at the config's ``[fixed]`` level (none by
default).

**Method.** The data are :func:`experiments.trial.analytic_data` with the rig (its planned
placement) and :func:`experiments.trial.evaluate`, the error budget's functions
(:mod:`experiments.error_budget`). Independent small errors add in variance to first order
(linearised least squares), so each figure's mean square over trials is
``E[F²] = b + a σ² + Σ_k c_k s_k²``. :func:`design` runs a small seeded Monte Carlo — a base
configuration (σ = ``sigma0_px``, no tolerance), σ alone at ``reference.sigma_px`` and each
tolerance alone at its ``reference`` level, on the same trials (common random numbers) — and
:func:`surrogate` reads the coefficients off their differences. :func:`fit` then minimises
the sum over the six figures of ``log(√E[F²] / paper)²`` over the levels (bounded by
:data:`PLAUSIBLE`, a real workshop's range); the fit is checked by a direct Monte Carlo at
the best levels (``verify_trials``), whose mean ± standard error per figure is what the
report compares, with each figure's trial-to-trial sd (the paper's figure is one trial).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd

from calib.errors import InputError

from . import trial

#: The free levels, in report order: the pixel noise and three placement tolerances.
FREE = ("sigma_px", "rod_position_mm", "map_placement_mm", "test_placement_mm")
#: The six figures fitted: (method, figure column) → the paper's value (Table 1: wang2022's
#: reprojection RMS per camera, px; Table 2: RMS against the map, mm).
PAPER = {("wang2022", "rms_px_cam1"): 0.3968, ("wang2022", "rms_px_cam2"): 0.3991,
         ("wang2022", "rms_x_map_mm"): 0.449, ("wang2022", "rms_y_map_mm"): 0.373,
         ("ma2014", "rms_x_map_mm"): 0.764, ("ma2014", "rms_y_map_mm"): 0.619}
#: Every figure recorded per trial (also those not fitted: the truth, ma2014's residual).
FIGURES = ("rms_px_cam1", "rms_px_cam2", "rms_x_mm", "rms_y_mm", "rms_x_map_mm",
           "rms_y_map_mm")
#: The range of each free level a real workshop could have (our choice): σ from the
#: rendered rig's random part of detection, 0.055 px (docs/findings.md §3: no real camera
#: is quieter than the simulated sensor), to 0.5 px; a rod in a drilled or milled target
#: hole within 0.5 mm; the target laid on printed lines by eye, and a test rod centred on a
#: printed cross, within 1 mm (3σ of a placement by eye on 0.3 mm lines is about 0.5 mm:
#: calib.tolerances.TYPICAL has 0.2 mm 1σ).
PLAUSIBLE = {"sigma_px": (0.055, 0.5), "rod_position_mm": (0.0, 0.5),
             "map_placement_mm": (0.0, 1.0), "test_placement_mm": (0.0, 1.0),
             "ma_placement_mm": (0.0, 1.0)}
#: The split hypothesis's extra level: ma2014's 15 single rods placed by their own process
#: (each rod off its special location by N(0, s²) per axis, in place of
#: ``map_placement_mm``, which then acts on wang2022's target only).
SPLIT = "ma_placement_mm"

_CONFIG_KEYS = {"kind", "name", "description", "seed", "trials", "verify_trials", "workers",
                "sigma0_px", "reference", "fixed", "rig"}


def is_paper_fit_config(path) -> bool:
    """Whether ``path`` is a paper-fit config (a TOML with ``kind = "paper_fit"``)."""
    p = Path(path)
    if not (p.is_file() and p.suffix == ".toml"):
        return False
    try:
        return tomllib.loads(p.read_text(encoding="utf-8")).get("kind") == "paper_fit"
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError):
        return False


def load_config(path) -> dict:
    """The paper-fit config (``experiments/paper_fit.toml``), checked; InputError naming
    the key. ``reference``: the level of each of :data:`FREE` in its design run;
    ``fixed``: other ``[tolerances]`` keys held at a level in every run."""
    p = Path(path)
    try:
        cfg = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"{p}: cannot read the paper-fit config: {exc}") from None
    bad = sorted(set(cfg) - _CONFIG_KEYS)
    if bad:
        raise InputError(f"{p}: unknown key {bad[0]!r}")
    for k in ("seed", "trials", "verify_trials", "workers"):
        v = cfg.get(k, 1)
        if not isinstance(v, int) or isinstance(v, bool) or v < (0 if k == "seed" else 1):
            raise InputError(f"{p}: {k} must be an integer >= {0 if k == 'seed' else 1}, "
                             f"got {v!r}")
    ref = cfg.get("reference", {})
    missing = [k for k in FREE if k not in ref]
    if missing or set(ref) - set(FREE):
        raise InputError(f"{p}: reference: needs exactly {', '.join(FREE)}")
    for k, v in ref.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InputError(f"{p}: reference.{k} must be a number > 0, got {v!r}")
    fixed = cfg.get("fixed", {})
    if set(fixed) & set(FREE):
        raise InputError(f"{p}: fixed: {sorted(set(fixed) & set(FREE))[0]!r} is a free level")
    s0 = cfg.get("sigma0_px", 0.055)
    if not (isinstance(s0, (int, float)) and 0 < s0 < ref["sigma_px"]):
        raise InputError(f"{p}: sigma0_px must be > 0 and below reference.sigma_px")
    return {"name": cfg.get("name", p.stem), "description": cfg.get("description", ""),
            "seed": cfg.get("seed", 14), "trials": cfg.get("trials", 8),
            "verify_trials": cfg.get("verify_trials", 16), "workers": cfg.get("workers", 1),
            "sigma0_px": float(s0), "reference": {k: float(ref[k]) for k in FREE},
            "fixed": dict(fixed), "rig": cfg.get("rig")}


def design(cfg: dict) -> list[tuple[str, dict]]:
    """The design's configurations ``[(name, levels), ...]``: ``base`` (σ = ``sigma0_px``),
    then each of :data:`FREE` alone at its reference level (the others at base)."""
    base = {"sigma_px": cfg["sigma0_px"], **{k: 0.0 for k in FREE[1:]}}
    return [("base", base)] + [(k, {**base, k: cfg["reference"][k]}) for k in FREE]


def _rig_at(rig, levels: dict, fixed: dict):
    """The rig with tolerances ``fixed`` plus the tolerance levels of ``levels``."""
    from dataclasses import fields

    zero = {f.name: [0.0, 0.0] if f.name == "map_scale_ppm" else 0.0
            for f in fields(rig.tolerances)}
    tol = {**zero, **fixed, **{k: float(v) for k, v in levels.items() if k != "sigma_px"}}
    return rig.with_overrides({"tolerances": tol})


def _one(job) -> list[dict]:
    """The rows of one (configuration, trial) job (runs in a worker)."""
    name, rig, sigma_px, t, seed = job
    d = trial.analytic_data(rig.cameras, sigma_px, seed, 0, t, rig=rig,
                            placements=rig.target.positions())
    rows, _, _ = trial.evaluate(d, rig.cameras, corrected=(False,))
    return [{"config": name, "trial": t, **{k: r.get(k, np.nan) for k in
             ("method", "status", *FIGURES)}} for r in rows]


def run(rig, configs: list, trials: int, seed: int, fixed: dict | None = None,
        workers: int = 1) -> pd.DataFrame:
    """Run configurations ``[(name, levels), ...]`` on trials ``0 .. trials-1`` (point 0).

    Parameters
    ----------
    rig : calib.rig.Rig
        The nominal rig (its tolerances are replaced).
    configs : list of (str, dict)
        ``levels``: ``sigma_px`` (px) and the tolerance levels of :data:`FREE` (mm, 1σ).
    trials, seed : int
    fixed : dict, optional
        Other tolerances held in every configuration.
    workers : int
        Processes (:func:`calib.workers.process_pool`); the rows do not depend on it.

    Returns
    -------
    pandas.DataFrame
        ``config, trial, method, status`` and :data:`FIGURES`, one row per config × trial ×
        method (uncorrected arms).
    """
    jobs = [(name, _rig_at(rig, lv, fixed or {}), float(lv["sigma_px"]), t, int(seed))
            for name, lv in configs for t in range(int(trials))]
    from calib.workers import concat_map

    return pd.DataFrame(concat_map(_one, jobs, workers,
                                   chunksize=max(1, len(jobs) // (4 * max(1, int(workers))))))


def verify(rig, levels: dict, trials: int, seed: int, fixed: dict | None = None,
           workers: int = 1) -> pd.DataFrame:
    """A direct Monte Carlo at ``levels`` (config ``best``). With :data:`SPLIT` in
    ``levels``, wang2022's rows come from a run with ``map_placement_mm`` and ma2014's from
    one with ``map_placement_mm`` = the split level: each method's data depend only on its
    own protocol's placement stream (:meth:`sim.as_built.AsBuilt.place`) and the shared
    test rods, so the two runs share the test pairs trial by trial."""
    base = {k: v for k, v in levels.items() if k != SPLIT}
    if SPLIT not in levels:
        return run(rig, [("best", base)], trials, seed, fixed, workers)
    both = run(rig, [("wang", base), ("ma", {**base, "map_placement_mm": levels[SPLIT]})],
               trials, seed, fixed, workers)
    keep = ((both["config"] == "wang") & (both["method"] == "wang2022")) | (
        (both["config"] == "ma") & (both["method"] == "ma2014"))
    return both[keep].assign(config="best").reset_index(drop=True)


def mean_square(rows: pd.DataFrame) -> pd.DataFrame:
    """Per config × method: the mean of each figure's square over the ok trials, and
    ``n`` (rows ``config, method``; columns :data:`FIGURES` and ``n``)."""
    ok = rows[rows["status"] == "ok"]
    g = ok.groupby(["config", "method"], sort=False)
    return (g[list(FIGURES)].apply(lambda d: (d ** 2).mean())
            .join(g.size().rename("n")))


def surrogate(rows: pd.DataFrame, cfg: dict) -> pd.DataFrame:
    """The coefficients of ``E[F²] = b + Σ_k c_k s_k²`` (``s``: :data:`FREE`) per method ×
    figure, from the design's rows (:func:`design`, module docstring).

    Returns
    -------
    pandas.DataFrame
        Index ``(method, figure)``; columns ``b`` and one per free level (its ``c_k``, in
        figure² per level²); negative differences (noise) are clipped to 0.
    """
    ms = mean_square(rows)
    s0 = cfg["sigma0_px"]
    out = []
    for method in dict.fromkeys(rows["method"]):
        base = ms.loc[("base", method), list(FIGURES)]
        for f in FIGURES:
            c = {}
            for k in FREE:
                d = float(ms.loc[(k, method), f] - base[f])
                ref2 = cfg["reference"][k] ** 2 - (s0 ** 2 if k == "sigma_px" else 0.0)
                c[k] = max(d, 0.0) / ref2
            b = max(float(base[f]) - c["sigma_px"] * s0 ** 2, 0.0)
            out.append({"method": method, "figure": f, "b": b, **c})
    return pd.DataFrame(out).set_index(["method", "figure"])


def predict(coef: pd.DataFrame, levels: dict) -> pd.Series:
    """``√E[F²]`` of every (method, figure) of ``coef`` at ``levels`` (:data:`FREE`, and
    optionally :data:`SPLIT`: then ma2014's ``map_placement_mm`` term takes that level)."""
    # on the frame's array: the same element-wise float64 operations as on its Series, bit
    # for bit, without pandas' per-operation overhead (the fits call this ~10^4 times)
    col = {c: i for i, c in enumerate(coef.columns)}
    a = coef.to_numpy(dtype=float)
    v = a[:, col["b"]].copy()
    at = coef.index.names.index("method")
    ma = np.array([key[at] == "ma2014" for key in coef.index], dtype=bool)
    for k in FREE:
        s2 = np.full(len(v), float(levels[k]) ** 2)
        if k == "map_placement_mm" and SPLIT in levels:
            s2[ma] = float(levels[SPLIT]) ** 2
        v = v + a[:, col[k]] * s2
    return pd.Series(np.sqrt(v), index=coef.index)


def objective(coef: pd.DataFrame, levels: dict) -> float:
    """Σ over :data:`PAPER`'s six figures of ``log(predicted / paper)²``."""
    p = predict(coef, levels)
    return float(sum(math.log(max(p[k], 1e-12) / v) ** 2 for k, v in PAPER.items()))


def fit(coef: pd.DataFrame, bounds: dict = PLAUSIBLE, split: bool = False) -> dict:
    """The levels within ``bounds`` that minimise :func:`objective` (L-BFGS-B from a grid of
    starts; deterministic); ``split``: also :data:`SPLIT` free.

    Returns
    -------
    dict
        ``levels`` (:data:`FREE` → value), ``objective``, ``at_bound`` (the levels that
        ended on a bound of ``bounds``), ``predicted`` (:func:`predict` at the levels).
    """
    from scipy.optimize import minimize

    free = (*FREE, SPLIT) if split else FREE
    lo = np.array([bounds[k][0] for k in free])
    hi = np.array([bounds[k][1] for k in free])

    def f(x):
        return objective(coef, dict(zip(free, x)))

    best = None
    for frac in (0.2, 0.5, 0.8):
        r = minimize(f, lo + frac * (hi - lo), method="L-BFGS-B", bounds=list(zip(lo, hi)))
        if best is None or r.fun < best.fun:
            best = r
    levels = {k: float(v) for k, v in zip(free, best.x)}
    tol = 1e-3 * (hi - lo)
    at = [k for k, v, a, b, t in zip(free, best.x, lo, hi, tol) if v - a < t or b - v < t]
    return {"levels": levels, "objective": float(best.fun), "at_bound": at,
            "predicted": predict(coef, levels)}


def ceiling(coef: pd.DataFrame, figure: tuple, hold: float = 0.10,
            bounds: dict = PLAUSIBLE) -> dict:
    """The largest ``figure`` (a key of :data:`PAPER`, e.g. ``("ma2014", "rms_x_map_mm")``)
    any levels within ``bounds`` give while every *other* method's fitted figures stay
    within ``hold`` (relative) of the paper's (SLSQP from a grid of starts).

    Returns
    -------
    dict
        ``levels``, ``value`` (the figure's predicted value there), ``paper`` and
        ``feasible`` (False: no levels hold the other figures; then ``value`` is NaN).
    """
    from scipy.optimize import minimize

    held = [k for k in PAPER if k[0] != figure[0]]
    lo = np.array([bounds[k][0] for k in FREE])
    hi = np.array([bounds[k][1] for k in FREE])

    def lv(x):
        return dict(zip(FREE, x))

    cons = [{"type": "ineq", "fun": (lambda x, k=k: hold - abs(
        predict(coef, lv(x))[k] / PAPER[k] - 1.0))} for k in held]
    best = None
    for frac in (0.1, 0.3, 0.5, 0.7):
        r = minimize(lambda x: -predict(coef, lv(x))[figure], lo + frac * (hi - lo),
                     method="SLSQP", bounds=list(zip(lo, hi)), constraints=cons)
        ok = all(c["fun"](r.x) > -1e-6 for c in cons)
        if ok and (best is None or r.fun < best.fun):
            best = r
    if best is None:
        return {"levels": None, "value": float("nan"), "paper": PAPER[figure],
                "feasible": False}
    return {"levels": {k: float(v) for k, v in lv(best.x).items()},
            "value": float(-best.fun), "paper": PAPER[figure], "feasible": True}


def contributions(coef: pd.DataFrame, levels: dict) -> pd.DataFrame:
    """Each term's share of ``E[F²]`` at ``levels`` per fitted figure (``b`` and
    :data:`FREE`; rows: :data:`PAPER`'s keys), and the figure with that term left out
    (``without_<k>``: "swap one input for the truth, keep the rest")."""
    out = []
    for key in PAPER:
        row = coef.loc[key]
        terms = {"b": row["b"], **{k: row[k] * levels[k] ** 2 for k in FREE}}
        tot = sum(terms.values())
        out.append({"method": key[0], "figure": key[1],
                    **{f"share_{k}": v / tot for k, v in terms.items()},
                    **{f"without_{k}": math.sqrt(tot - terms[k]) for k in FREE}})
    return pd.DataFrame(out)


def compare(rows: pd.DataFrame) -> pd.DataFrame:
    """The verification run against the paper: per fitted figure its Monte Carlo mean,
    standard error, trial-to-trial sd, the paper's value, the ratio and the z-score of
    the paper's one trial ``(paper − mean) / sd``."""
    ok = rows[rows["status"] == "ok"]
    out = []
    for (method, f), v in PAPER.items():
        x = ok.loc[ok["method"] == method, f].to_numpy(float)
        m, sd = float(np.mean(x)), float(np.std(x, ddof=1))
        out.append({"method": method, "figure": f, "paper": v, "fit": m,
                    "se": sd / math.sqrt(len(x)), "sd": sd, "ratio": m / v,
                    "z": (v - m) / sd, "n": len(x)})
    return pd.DataFrame(out)


def gap(rows: pd.DataFrame) -> pd.DataFrame:
    """ma2014 over wang2022, per trial (they measure the same test pairs), per axis of
    Table 2 against the map: the ratio's mean and sd over trials, the paper's ratio and the
    share of trials whose ratio reaches it."""
    ok = rows[rows["status"] == "ok"]
    out = []
    for f in ("rms_x_map_mm", "rms_y_map_mm"):
        w = ok[ok["method"] == "wang2022"].set_index("trial")[f]
        m = ok[ok["method"] == "ma2014"].set_index("trial")[f]
        r = (m / w).dropna().to_numpy(float)
        paper = PAPER[("ma2014", f)] / PAPER[("wang2022", f)]
        out.append({"figure": f, "paper": paper, "mean": float(np.mean(r)),
                    "sd": float(np.std(r, ddof=1)), "reach": float(np.mean(r >= paper)),
                    "n": len(r)})
    return pd.DataFrame(out)


__all__ = ["FREE", "SPLIT", "PAPER", "FIGURES", "PLAUSIBLE", "is_paper_fit_config", "load_config",
           "design", "run", "verify", "mean_square", "surrogate", "predict", "objective", "fit",
           "ceiling", "contributions", "gap", "compare"]
