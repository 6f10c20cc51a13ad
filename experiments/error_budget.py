"""The error budget: what each tolerance costs Tables 1 and 2 (analytic Monte Carlo).

SYNOPSIS::

    from calib.rig import load_rig
    from experiments import error_budget as eb
    rig = load_rig()
    rows = eb.run(rig, eb.typical_levels(), trials=8, seed=14, sigma_px=0.055)
    table = eb.summarise(rows)      # one row per source × arm: mean ± sd, excess, share
    eb.write_report(table, "reports", "error_budget", how="...")   # .md, .csv, .png

    # linescan report experiments/error_budget.toml   -> reports/error_budget.{md,csv,png}
    # linescan budget my_rig.toml --out out/budget    -> the user's rig, its own tolerances

**Sources.** Each key of ``[tolerances]`` (:mod:`calib.tolerances`; the print distortion
carries its wavelength) is one source. The budget runs ``none`` (every tolerance zero:
pixel noise only), each source alone at its level, then ``all`` of them together; every
configuration on the same trials (point 0, trials ``0 .. n-1`` of
:mod:`experiments.seeds`: common random numbers, so two configurations differ by their
tolerances, not by their pixel noise; each source's draw is its own stream of
:func:`sim.as_built.draw`, so ``all`` holds the very draws of the single sources).

**Data.** :func:`experiments.trial.analytic_data` with the rig (its planned placement,
``rig.target.positions()``) and its draw: the rods stand where the rig as built puts
them, the as-built cameras project them with i.i.d. N(0, σ²) px, calibration and
measurement know only the map and the design. ``corrected`` adds each method's arm
with the detection-bias correction told the measured lasers and rod diameter; analytic
data have no detection bias, so that arm measures only what a correction told wrong
values costs (the sources that act through light need rendered data: issue #14).

**Rendered rows** (``data="rendered"``, :func:`rendered_configurations`): the sources
that act through light, where analytic data cannot stand in, on rendered trials
(:func:`experiments.rendered.rendered_data`, the same trials and seeds as the analytic
ones, the render seed per trial): the rod's own tilt and the plate's bow and twist
(:data:`LIGHT_SOURCES`: they change which part of the rod the sheet lights and the pixel
sees) and laser speckle (``speckle``: ``[optics] speckle`` at an f-number, not a
tolerance). ``none`` is then the rendered rig without them (the detector's own error
included: compare a rendered row with the rendered ``none``, never with the analytic one),
``all`` all of them together. Each trial runs every method uncorrected and corrected,
the correction told the lasers, rod diameter and PSF as measured.

**Figures** (mean and sd over trials): Table 1's reprojection RMS per camera
(``rms_px_cam1/2``) and Table 2's RMS per axis against the truth (``rms_x_mm``) and
against the map (``rms_x_map_mm``, the paper's figure). **Sensitivity**: errors add in
quadrature, so a source's ``excess`` in a figure is ``sqrt(F_s² − F_none²)`` (0 when
negative) and its ``share`` ``(F_s² − F_none²) / (F_all² − F_none²)``; ``per_unit`` is
the excess per unit of its tolerance. Tighten first the source with the largest share.
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pandas as pd

from calib.errors import InputError

from . import trial

#: Figures of the budget, in report order.
FIGURES = ("rms_px_cam1", "rms_px_cam2", "rms_x_mm", "rms_y_mm", "rms_x_map_mm",
           "rms_y_map_mm")
#: The random part of detection on the rendered default rig, px (docs/findings.md §2:
#: 0.055 px): the budget's pixel noise unless told otherwise.
DEFAULT_SIGMA_PX = 0.055
#: Keys that travel with another (not a source of their own).
COMPANIONS = {"map_distortion_mm": ("map_distortion_wavelength_mm",)}
#: The tolerances that act through light: the budget's rendered rows (module docstring).
LIGHT_SOURCES = ("rod_tilt_deg", "plate_bow_mm", "plate_twist_mm")
#: The rendered rows' name of laser speckle (``[optics]``, :mod:`sim.speckle`).
SPECKLE = "speckle"
#: Samples per pixel of the rendered rows: ours, the 64 spp of the placement and rod
#: surface studies (reports/placement.md): ~0.1 px of Monte Carlo noise per rod centre,
#: removed from each source's excess by the common ``none`` rows on the same seeds.
RENDERED_SPP = 64


def sources() -> list[str]:
    """The tolerance keys that are sources, in ``[tolerances]`` order."""
    from calib.tolerances import Tolerances

    skip = {c for v in COMPANIONS.values() for c in v}
    return [f.name for f in fields(Tolerances) if f.name not in skip]


def typical_levels() -> dict:
    """``{key: typical 1σ}`` (:data:`calib.tolerances.TYPICAL`), companions included."""
    from calib.tolerances import TYPICAL

    return dict(TYPICAL)


def rig_levels(rig) -> dict:
    """The rig's own non-zero tolerances as levels (with their companions)."""
    tol = rig.tolerances
    out = {}
    for k in tol.nonzero():
        v = getattr(tol, k)
        out[k] = list(v) if isinstance(v, tuple) else v
        for c in COMPANIONS.get(k, ()):
            out[c] = getattr(tol, c)
    return out


def configurations(rig, levels: dict) -> list[tuple[str, object]]:
    """``[(source, rig), ...]``: ``none``, each source of ``levels`` alone, ``all``."""
    base = {f.name: [0.0, 0.0] if f.name == "map_scale_ppm" else 0.0
            for f in fields(rig.tolerances)}
    none = rig.with_overrides({"tolerances": base})
    out = [("none", none)]
    for s in sources():
        if s not in levels:
            continue
        one = {**base, s: levels[s], **{c: levels[c] for c in COMPANIONS.get(s, ())
                                        if c in levels}}
        out.append((s, none.with_overrides({"tolerances": one})))
    out.append(("all", none.with_overrides({"tolerances": {**base, **levels}})))
    return out


def rendered_configurations(rig, levels: dict, f_number: float = 0.0):
    """``[(source, rig), ...]`` of the rendered rows: ``none`` (every tolerance zero,
    speckle off), each of :data:`LIGHT_SOURCES` in ``levels`` alone, ``speckle`` at
    ``f_number`` (0: none), then ``all`` of them together."""
    light = {k: v for k, v in levels.items() if k in LIGHT_SOURCES}
    cfg = configurations(rig, light)
    off = {"optics": {"speckle": False}}
    out = [(s, r.with_overrides(off)) for s, r in cfg[:-1]]
    if f_number > 0:
        spk = {"optics": {"speckle": True, "f_number": float(f_number)}}
        out.append((SPECKLE, cfg[0][1].with_overrides(spk)))
        out.append(("all", cfg[-1][1].with_overrides(spk)))
    else:
        out.append(("all", cfg[-1][1].with_overrides(off)))
    return out


def lit_configurations(rig, levels: dict, f_number: float = 0.0):
    """:func:`rendered_configurations`, refused (InputError) when none of the sources
    that act through light is set: nothing for rendered rows to show."""
    cfgs = rendered_configurations(rig, levels, f_number)
    if len(cfgs) < 3:
        raise InputError("--rendered: none of the sources that act through light is set "
                         f"({', '.join(LIGHT_SOURCES)} in [tolerances], or [optics] "
                         "speckle = true)")
    return cfgs


def _one(job) -> list[dict]:
    """The rows of one (source, rig, trial) job (runs in a worker)."""
    source, rig, t, seed, sigma_px, corrected, data, spp, threads = job
    if data == "rendered":
        from . import rendered
        d = rendered.rendered_data(rig, spp, seed, 0, t, vary_render_seed=True, threads=threads,
                                   illumination="rig" if corrected else None)
    else:
        d = trial.analytic_data(rig.cameras, sigma_px, seed, 0, t, rig=rig,
                                placements=rig.target.positions(),
                                illumination="known" if corrected else None)
    rows, _, _ = trial.evaluate(d, rig.cameras, corrected=(False, True) if corrected
                                else (False,))
    return [{"source": source, "trial": t, **{k: r.get(k, np.nan) for k in
             ("method", "corrected", "status", *FIGURES)}} for r in rows]


def run(rig, levels: dict, trials: int, seed: int, sigma_px: float = DEFAULT_SIGMA_PX,
        corrected: bool = False, workers: int = 1, progress: bool = False,
        data: str = "analytic", spp: int = RENDERED_SPP,
        f_number: float = 0.0) -> pd.DataFrame:
    """Run the budget: every configuration (:func:`configurations`; rendered:
    :func:`rendered_configurations`) on ``trials`` trials.

    Parameters
    ----------
    rig : calib.rig.Rig
        The nominal rig (its tolerances are replaced by ``levels``).
    levels : dict
        ``{tolerance key: 1σ}`` of the sources to run (e.g. :func:`typical_levels`).
    trials, seed : int
    sigma_px : float
        Pixel noise of the observations and test pairs, px.
    corrected : bool
        Also the corrected arms (module docstring).
    workers : int
        Processes (:func:`calib.workers.process_pool`); the rows do not depend on it.
    data : {"analytic", "rendered"}
        Rendered: the rows of the sources that act through light (module docstring);
        ``sigma_px`` is then unused (the detector's own error), ``spp`` the samples per
        pixel and ``f_number`` the speckle row's stop (0: no speckle row).

    Returns
    -------
    pandas.DataFrame
        ``source, trial, method, corrected, status`` and :data:`FIGURES`, one row per
        configuration × trial × arm.
    """
    if int(trials) < 1:
        raise InputError(f"--trials must be >= 1, got {trials}")
    if not (math.isfinite(sigma_px) and sigma_px >= 0):
        raise InputError(f"--sigma-px must be a finite number >= 0, got {sigma_px}")
    if data not in ("analytic", "rendered"):
        raise InputError(f"budget: data must be analytic or rendered, got {data!r}")
    cfgs = (lit_configurations(rig, levels, f_number) if data == "rendered"
            else configurations(rig, levels))
    threads = 1 if int(workers) > 1 else None
    jobs = [(s, r, t, int(seed), float(sigma_px), bool(corrected), data, int(spp), threads)
            for s, r in cfgs for t in range(int(trials))]
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc=f"budget ({data})", unit="trial", disable=not progress,
               leave=False)
    from calib.workers import concat_map

    try:
        out = concat_map(_one, jobs, workers, on_done=lambda: bar.update(1),
                         chunksize=max(1, len(jobs) // (4 * max(1, int(workers)))))
    finally:
        bar.close()
    return pd.DataFrame(out)


def summarise(rows: pd.DataFrame, levels: dict | None = None) -> pd.DataFrame:
    """The budget table: per source × arm the mean and sd of each figure over trials, and
    each source's ``excess``, ``share`` and ``per_unit`` (module docstring).

    Returns
    -------
    pandas.DataFrame
        ``source, level, method, corrected, n_ok``, ``<figure>``, ``<figure>_sd``,
        ``<figure>_excess``, ``<figure>_share``, ``<figure>_per_unit`` for each of
        :data:`FIGURES`; sources in run order, ``none`` first and ``all`` last.
    """
    ok = rows[rows["status"] == "ok"]
    order = list(dict.fromkeys(rows["source"]))
    g = ok.groupby(["source", "method", "corrected"], sort=False)
    tab = g[list(FIGURES)].mean()
    sd = g[list(FIGURES)].std(ddof=1).add_suffix("_sd")
    tab = tab.join(sd).join(g.size().rename("n_ok")).reset_index()
    tab["level"] = [np.nan if s in ("none", "all") or levels is None or s not in levels
                    else float(np.max(levels[s])) for s in tab["source"]]
    for f in FIGURES:
        base = tab[tab["source"] == "none"].set_index(["method", "corrected"])[f]
        alls = tab[tab["source"] == "all"].set_index(["method", "corrected"])[f]
        key = list(zip(tab["method"], tab["corrected"]))
        b = np.array([base.get(k, np.nan) for k in key])
        a = np.array([alls.get(k, np.nan) for k in key])
        d2 = tab[f].to_numpy() ** 2 - b ** 2
        tab[f"{f}_excess"] = np.sqrt(np.clip(d2, 0, None))
        with np.errstate(divide="ignore", invalid="ignore"):
            tab[f"{f}_share"] = d2 / (a ** 2 - b ** 2)
            tab[f"{f}_per_unit"] = tab[f"{f}_excess"] / tab["level"]
    tab["_o"] = tab["source"].map({s: i for i, s in enumerate(order)})
    tab = tab.sort_values(["corrected", "method", "_o"], ascending=[True, False, True])
    return tab.drop(columns="_o").reset_index(drop=True)
