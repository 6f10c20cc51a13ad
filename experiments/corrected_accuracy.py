"""Corrected accuracy on rendered data against the analytic arm at the detector's random σ
(target: within two standard errors of the ratio).

SYNOPSIS::

    from experiments import corrected_accuracy as ca
    sig = ca.random_part_px([ca.random_part_table(d) for d in rendered_trials])
    res = ca.check(rendered_rows, rig.cameras, rig.target.positions(), sig, seed=1,
                   trials=100, rig=rig)
    ca.write(res, "reports", variance="...")

Once the detection bias is removed, what is left of the detection error should be
its random part, and wang2022 on the corrected rendered data should then measure
Table 2's points as well as wang2022 on analytic data with i.i.d. noise of that σ.

The random part is the spread of each calibration rod's detected ``u`` over the
trials (each trial draws its own render seed and sensor noise): per rod and
camera the deviations from that rod's mean over trials, pooled,
``σ² = Σ (u − ū_rod)² / Σ (n_rod − 1)``. The analytic arm projects the same rig's
cameras at the same placements, adds N(0, σ²) to every ``u`` (calibration and test
pairs), and calibrates wang2022 uncorrected (there is no bias to correct).

**A rig with ``[tolerances]``.** Each rendered trial is then of its own rig as built
(:func:`sim.as_built.draw`), so Table 2's spread over the rendered trials holds the draw
too. The reference follows it: its analytic trials draw their rigs from the same
tolerances (:func:`experiments.trial.analytic_data` with ``rig``; streams of point
:data:`POINT`, so independent draws of the same distribution), and the random part is
pooled over each rod's detection error ``u − u_true`` rather than its ``u``
(:func:`random_part_table`), since the draw moves the true ``u`` from trial to trial. The
check's scope is then the geometry: the rendered corrected arm is told the lasers, rod
diameter and PSF as measured (``laser_measurement_mm`` …), and what a wrong measurement
leaves of the detection bias has no counterpart in the analytic reference, which has no
bias; a failure then says that this residual (or a render-only source: rod tilt, plate
bow through the light, speckle) costs accuracy (:func:`lines` says so). Without
tolerances both are exactly what they were.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from calib.fileio import write_atomic

from . import metrics, protocol, trial

#: The check passes when the rendered/analytic ratio of the mean RMS is within this many
#: standard errors of 1 (the "twice its standard error" of docs/findings.md), the
#: standard error from :func:`ratio_se` and the multiplier raised to Student's t at the
#: same two-sided level (95.45 %) for the Welch–Satterthwaite degrees of freedom: with 10
#: rendered trials the sd of their mean is itself known to only ±24 %, and z = 2 would
#: fail a correct rendering in ~7 % of runs instead of 4.55 % (tests/test_reproduce.py
#: checks the rate over repeated simulated checks).
Z_SCORE = 2.0
#: Seed offset of the analytic reference: its streams must not repeat the rendered trials'.
POINT = 1


def random_part_table(data) -> pd.DataFrame:
    """The table of one rendered trial (:class:`experiments.trial.TrialData`) that
    :func:`random_part_px` pools: wang2022's observations; for a rig with ``[tolerances]``
    their detection errors (``aux["detection_error"]``, ``u`` = u − u_true, px), whose
    spread over trials the draw of the rig as built does not enter (module docstring)."""
    return data.aux.get("detection_error", data.obs["wang2022"])


def random_part_px(observations: list) -> dict:
    """Pooled spread of each rod's detected ``u`` over trials, px.

    Parameters
    ----------
    observations : list of DataFrame
        One observations table per trial (``camera, translation, rod, u``), same rods.

    Returns
    -------
    dict
        ``sigma_px``, ``dof`` (Σ (n_rod − 1)), ``n_rods`` (rods seen in ≥ 2 trials),
        ``n_trials``, and ``sigma_robust_px``: 1.4826 × the median |deviation|, scaled
        by √(N / dof) like the pooled σ, which a few gross detection failures (a rod
        matched to its neighbour's hump in one trial) do not inflate.
    """
    df = pd.concat([o.assign(_trial=i) for i, o in enumerate(observations)], ignore_index=True)
    df = df[np.isfinite(df["u"])]
    g = df.groupby(["camera", "translation", "rod"])["u"]
    dev = df["u"] - g.transform("mean")
    n = g.transform("size")
    keep = n >= 2
    dof = int((g.size()[g.size() >= 2] - 1).sum())
    ss = float((dev[keep] ** 2).sum())
    robust = (1.4826 * float(np.median(np.abs(dev[keep]))) * math.sqrt(int(keep.sum()) / dof)
              if dof else float("nan"))
    return {"sigma_px": math.sqrt(ss / dof) if dof else float("nan"), "dof": dof,
            "n_rods": int((g.size() >= 2).sum()), "n_trials": len(observations),
            "sigma_robust_px": robust}


def ratio_se(a, b, sigma_dof: int | None = None) -> dict:
    """Standard error of ``mean(a) / mean(b)`` and the tolerance of the check.

    Delta method for a ratio of independent means: the relative variance of the ratio is
    the sum of those of the means, ``sd(a)² / (n_a mean(a)²) + sd(b)² / (n_b mean(b)²)``,
    plus, when the analytic reference ``b`` was computed at a σ estimated with
    ``sigma_dof`` degrees of freedom (:func:`random_part_px`), that σ's: ``b``'s RMS is
    proportional to σ and ``σ̂² dof / σ² ~ χ²(dof)``, relative variance ``1 / (2 dof)``.

    Returns
    -------
    dict
        ``ratio``, ``se`` (its standard error), ``dof`` (Welch–Satterthwaite), ``t`` (the
        multiplier: Student's t at the two-sided level of :data:`Z_SCORE` normal standard
        errors) and ``tolerance`` = ``t × se``.
    """
    from scipy import stats

    a, b = np.asarray(a, float), np.asarray(b, float)
    ratio = float(a.mean() / b.mean())
    parts = [(a.var(ddof=1) / (a.size * a.mean() ** 2), a.size - 1),
             (b.var(ddof=1) / (b.size * b.mean() ** 2), b.size - 1)]
    if sigma_dof:
        parts.append((1.0 / (2.0 * sigma_dof), sigma_dof))
    v = sum(p for p, _ in parts)
    dof = v ** 2 / sum(p ** 2 / d for p, d in parts if p > 0) if v > 0 else math.inf
    t = float(stats.t.isf(stats.norm.sf(Z_SCORE), dof))
    se = abs(ratio) * math.sqrt(v)
    return {"ratio": ratio, "se": se, "dof": float(dof), "t": t, "tolerance": t * se}


def analytic_reference(cameras, placements, sigma_px: float, seed: int, trials: int,
                       points_mm=protocol.TEST_POINTS_MM, rig=None) -> pd.DataFrame:
    """wang2022 on analytic data at ``sigma_px``: one row per trial, ``rms_x_mm``,
    ``rms_y_mm`` (the same scoring as :func:`experiments.trial.evaluate`: against the
    truth). ``rig`` (whose cameras are ``cameras``): each trial draws its rig as built from
    its ``[tolerances]`` (:func:`experiments.trial.analytic_data`); None, or all zero: the
    fixed rig ``cameras``, bit for bit. Cached (:mod:`experiments.result_cache`: the key
    holds every argument, the rig's content hash when it has tolerances, and the code)."""
    from . import result_cache

    rig = None if rig is None or rig.tolerances.is_zero else rig
    P = np.asarray(points_mm, float)
    cols = ["translation", "rod", "X_w", "Y_w"]
    parts = {"cameras": [c.to_dict() for c in cameras], "sigma_px": float(sigma_px),
             "placements": None if placements is None else placements[cols].to_numpy(float),
             "seed": int(seed), "trials": int(trials), "points_mm": P}
    if rig is not None:
        parts["rig"] = rig.content_hash()
    return result_cache.cached("corrected-accuracy-reference", parts,
                               lambda: _reference(cameras, placements, sigma_px, seed, trials,
                                                  P, rig))


def _reference(cameras, placements, sigma_px, seed, trials, points_mm, rig) -> pd.DataFrame:
    from calib.errors import LinescanError
    from calib.stereo import calibrate

    out = []
    for t in range(int(trials)):
        d = trial.analytic_data(cameras, sigma_px, seed, POINT, t, points_mm=points_mm,
                                placements=placements, rig=rig)
        try:
            model = calibrate(d.obs["wang2022"], method="wang2022", sigma_px=sigma_px)
            p = metrics.measure_points(model, *d.u_test_px, d.points_mm, sigma_px)
        except LinescanError:
            continue
        s = metrics.summarise(model, p, cameras)
        out.append({"trial": t, "rms_x_mm": s["rms_x_mm"], "rms_y_mm": s["rms_y_mm"]})
    return pd.DataFrame(out)


def check(rendered_rows: pd.DataFrame, cameras, placements, sigma: dict, seed: int,
          trials: int, rig=None) -> dict:
    """Compare wang2022's corrected rendered RMS with the analytic reference at σ.

    ``rig``: the rendered trials' nominal rig; with ``[tolerances]`` the reference draws
    its trials' rigs from them too (:func:`analytic_reference`; module docstring).

    Returns a dict with ``sigma`` (of :func:`random_part_px`), per axis the rendered
    and analytic mean ± sd, the ratio rendered/analytic, its standard error and
    ``tolerance`` (:func:`ratio_se`), ``within`` (|ratio − 1| ≤ tolerance), ``passed``
    (both axes), and, for a rig with tolerances, ``tolerances``: its non-zero keys."""
    r = rendered_rows[(rendered_rows["status"] == "ok") & (rendered_rows["method"] == "wang2022")
                      & rendered_rows["corrected"].astype(bool)]
    ref = analytic_reference(cameras, placements, sigma["sigma_px"], seed, trials, rig=rig)
    res = {"sigma": sigma, "analytic_trials": len(ref), "rendered_trials": len(r),
           "z_score": Z_SCORE, "axes": {}}
    if rig is not None and not rig.tolerances.is_zero:
        res["tolerances"] = list(rig.tolerances.nonzero())
    rob = analytic_reference(cameras, placements, sigma["sigma_robust_px"], seed, trials,
                             rig=rig) if np.isfinite(sigma.get("sigma_robust_px", np.nan)) \
        else None
    for axis in ("x", "y"):
        a, b = r[f"rms_{axis}_mm"], ref[f"rms_{axis}_mm"]
        se = ratio_se(a, b, sigma.get("dof"))
        res["axes"][axis.upper()] = {
            "rendered_mean_mm": float(a.mean()), "rendered_sd_mm": float(a.std(ddof=1)),
            "analytic_mean_mm": float(b.mean()), "analytic_sd_mm": float(b.std(ddof=1)),
            "ratio": se["ratio"], "ratio_se": se["se"], "tolerance": se["tolerance"],
            "within": bool(abs(se["ratio"] - 1) <= se["tolerance"]),
            "rendered_median_mm": float(a.median())}
        if rob is not None and len(rob):
            res["axes"][axis.upper()].update(
                analytic_robust_mean_mm=float(rob[f"rms_{axis}_mm"].mean()),
                ratio_robust=float(a.mean() / rob[f"rms_{axis}_mm"].mean()))
    res["passed"] = all(v["within"] for v in res["axes"].values())
    return res


def lines(res: dict) -> list[str]:
    """The comparison in sentences (reproduce's summary and ``corrected_accuracy.md``)."""
    s = res["sigma"]
    out = [f"random part of the detection error: σ = {s['sigma_px']:.4f} px (spread of each "
           f"rod's detected u over {s['n_trials']} trials, pooled over {s['n_rods']} rod "
           f"images, {s['dof']} degrees of freedom); robust (MAD) σ = "
           f"{s.get('sigma_robust_px', float('nan')):.4f} px"]
    for axis, v in res["axes"].items():
        out.append(f"{axis}: wang2022 corrected rendered RMS {v['rendered_mean_mm']:.3f} ± "
                   f"{v['rendered_sd_mm']:.3f} mm ({res['rendered_trials']} trials) vs analytic "
                   f"at σ {v['analytic_mean_mm']:.3f} ± {v['analytic_sd_mm']:.3f} mm "
                   f"({res['analytic_trials']} trials): ratio {v['ratio']:.3f} ± "
                   f"{v['ratio_se']:.3f} "
                   f"(standard error; {'within' if v['within'] else 'NOT within'} "
                   f"±{v['tolerance']:.3f})"
                   f"; median rendered {v['rendered_median_mm']:.3f} mm"
                   + (f"; analytic at the robust σ {v['analytic_robust_mean_mm']:.3f} mm, ratio "
                      f"{v['ratio_robust']:.3f}" if "ratio_robust" in v else ""))
    if res.get("tolerances"):
        out.append("with [tolerances] (" + ", ".join(res["tolerances"]) + "): each rendered "
                   "and each analytic trial draws its own rig as built from them, and σ pools "
                   "each rod's detection error u − u_true; what the correction is told wrong "
                   "(the measured lasers, diameter, PSF) and the render-only sources are not "
                   "in the analytic reference, so a failure can be theirs")
    out.append("corrected-accuracy check: " + ("passed" if res["passed"] else "FAILED"))
    return out


def write(res: dict, out_dir, variance: str) -> Path:
    """Write ``corrected_accuracy.md``."""
    body = ["# Corrected accuracy: rendered data against the analytic arm\n",
            "On the rendered rig, wang2022's Table-2 RMS after the detection-bias "
            "correction against wang2022 on analytic data (same cameras, same placements, "
            "same 21 test points) with i.i.d. Gaussian pixel noise of σ equal to the random "
            "part of the rendered detection error (the spread of each calibration rod's "
            "detected u over the trials, pooled). Target: the ratio within "
            f"{res['z_score']:g} standard errors of 1 (delta method over the trials and "
            "the σ estimate, the multiplier raised to Student's t for the "
            "Welch–Satterthwaite degrees of freedom).\n",
            f"Error bars (sd over trials), rendered: {variance} Analytic: the i.i.d. pixel "
            "noise only.\n", *[f"- {x}" for x in lines(res)], ""]
    path = Path(out_dir) / "corrected_accuracy.md"
    write_atomic(path, "\n".join(body))
    return path
