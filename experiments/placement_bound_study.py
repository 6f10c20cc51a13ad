"""Why wang2022p's offsets miss 0.1 mm RMS at 0.3 mm placement error, and which design
reaches it: the information bound against Monte Carlo (issue 15).

SYNOPSIS::

    .venv/bin/python -m experiments.placement_bound_study --trials 200 --design-trials 100 \
        --seed 15 --report reports                         # reports/placement_bound.md
    from experiments.placement_bound_study import DESIGNS, design_table, monte_carlo
    tab = design_table()                                  # the bound per design
    mc = monte_carlo(DESIGNS[0], trials=50)               # estimated against true offsets

The bound is :mod:`experiments.placement_bound`'s. The Monte Carlo is analytic
(:func:`experiments.trial.analytic_data`, Table 1's rig, σ = 0.05 px, each placement off
its map by d ~ N(0, s² I) and ψ ~ N(0, (s / 350 mm)²), the design's rods given as
``placements``) and calibrated by :func:`calib.stereo.calibrate` with
``method="wang2022p"``, told S = s or ``"auto"``: the code path of ``linescan calibrate``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from calib.fileio import write_atomic

from . import placement_bound as pb
from . import placement_study, protocol, trial

#: The issue's placement error s, mm, and detection noise, px (issue 15's target).
S_MM = 0.3
SIGMA_PX = placement_study.SIGMA_PX
#: The issue's target on the offsets' RMS error, mm.
TARGET_MM = 0.1


@dataclass(frozen=True)
class Design:
    """A calibration design of :func:`experiments.placement_bound.design` and its prior."""

    label: str
    kind: str = "zigzag"
    n: int = 7
    rotation_deg: float = 0.0
    inset_mm: float = 0.0
    S_mm: float = S_MM
    sigma_px: float = SIGMA_PX

    def positions(self) -> pd.DataFrame:
        return pb.design(self.kind, self.n, self.rotation_deg, self.inset_mm)


#: The designs of the report (ours: the issue's, then one change at a time, then the two
#: that reach the target with every rod ≥ 10 px from its neighbours). The first is the
#: issue's design; the Monte Carlo checks it and the first two marked ``reach``.
DESIGNS = (
    Design("issue: zigzag, 7 parallel translations"),
    Design("planned layout (scenes/default.toml, `linescan plan`)", kind="planned"),
    Design("σ = 0.01 px", sigma_px=0.01),
    Design("σ = 0.001 px", sigma_px=0.001),
    Design("S = s = 0.2 mm", S_mm=0.2),
    Design("S = s = 0.15 mm", S_mm=0.15),
    Design("zigzag 14", n=14),
    Design("zigzag 21", n=21),
    Design("zigzag 24", n=24),
    Design("zigzag 28", n=28),
    Design("zigzag 7, rotated ±10°, rows 200 mm in", rotation_deg=10.0, inset_mm=200.0),
    Design("zigzag 14, rotated ±10°, rows 200 mm in", n=14, rotation_deg=10.0, inset_mm=200.0),
    Design("zigzag 21, rotated ±10°, rows 200 mm in", n=21, rotation_deg=10.0, inset_mm=200.0),
)
#: Indices into :data:`DESIGNS` checked by Monte Carlo besides the issue's.
CHECKED = (12, 9)


def bound_of(d: Design):
    """``(bound, positions)`` of a design (:func:`experiments.placement_bound.fisher_bound`)."""
    P = d.positions()
    return pb.fisher_bound(P, d.S_mm, d.sigma_px), P


def design_table(designs=DESIGNS) -> pd.DataFrame:
    """Per design: ``label, n, rms_mm`` (the bound), ``floor_mm`` (σ → 0), ``fit_mm``
    (the fit's own covariance at the truth, :func:`experiments.placement_bound.fit_bound`),
    ``gap_px`` (:func:`experiments.placement_bound.min_gap_px`), ``null_dim``, ``reach``
    (bound ≤ :data:`TARGET_MM`), ``weak_sd_mm`` (sd of the five least-seen eigen-directions,
    largest first)."""
    rows = []
    for d in designs:
        b, P = bound_of(d)
        w = np.sort(np.linalg.eigvalsh(b.C_off))[::-1]
        rows.append({"label": d.label, "n": P["translation"].nunique(), "S_mm": d.S_mm,
                     "sigma_px": d.sigma_px, "rms_mm": b.rms_mm, "floor_mm": b.floor_rms_mm,
                     "fit_mm": pb.fit_bound(P, d.S_mm, d.sigma_px), "gap_px": pb.min_gap_px(P),
                     "null_dim": b.null_dim, "reach": b.rms_mm <= TARGET_MM,
                     "weak_sd_mm": np.sqrt(w[:5])})
    return pd.DataFrame(rows)


def monte_carlo(d: Design, trials: int = 200, seed: int = 15, point: int = 0,
                arms=("S=s", "auto")) -> pd.DataFrame:
    """Estimated against true offsets of wang2022p on ``trials`` analytic trials of design
    ``d`` (true placement σ s = ``d.S_mm``), per arm (``"S=s"``: told S = s; ``"auto"``).

    Returns
    -------
    DataFrame
        ``arm, trial, translation, ex_mm, ey_mm`` (estimate − true) and ``sx_mm, sy_mm``
        (the fit's posterior σ).
    """
    from calib.stereo import calibrate

    P = d.positions()
    rot = math.degrees(d.S_mm / pb.HALF_LENGTH_MM)
    rows = []
    for t in range(int(trials)):
        data = trial.analytic_data(protocol.DEFAULT_CAMERAS, d.sigma_px, seed, point, t,
                                   placements=P, placement_mm=d.S_mm, placement_rot_deg=rot)
        true = data.aux["placement_true"]["wang2022"]
        for arm in arms:
            m = calibrate(data.obs["wang2022p"], method="wang2022p", sigma_px=d.sigma_px,
                          placement_sigma_mm=d.S_mm if arm == "S=s" else "auto")
            b = m.fit_info["placement"]
            est, sd = np.asarray(b["offset_mm"]), np.asarray(b["offset_sigma_mm"])
            rows.append(pd.DataFrame({"arm": arm, "trial": t, "translation": b["translations"],
                                      "ex_mm": est[:, 0] - true["dx_mm"].to_numpy(),
                                      "ey_mm": est[:, 1] - true["dy_mm"].to_numpy(),
                                      "sx_mm": sd[:, 0], "sy_mm": sd[:, 1]}))
    return pd.concat(rows, ignore_index=True)


def mc_summary(mc: pd.DataFrame, bound: float) -> pd.DataFrame:
    """Per arm: the offsets' RMS error (mm) with its standard error (from the spread of
    the trials' mean squares, delta method), the fit's own RMS σ, and RMS / bound."""
    out = []
    for arm, g in mc.groupby("arm", sort=False):
        ms = (g["ex_mm"] ** 2 + g["ey_mm"] ** 2).groupby(g["trial"]).mean() / 2
        rms = math.sqrt(ms.mean())
        se = ms.std(ddof=1) / math.sqrt(len(ms)) / (2 * rms)
        fit = math.sqrt(np.mean(np.r_[g["sx_mm"], g["sy_mm"]] ** 2))
        out.append({"arm": arm, "trials": len(ms), "rms_mm": rms, "se_mm": se, "fit_mm": fit,
                    "ratio": rms / bound, "ratio_se": se / bound})
    return pd.DataFrame(out)


def motion_errors(mc: pd.DataFrame, b, P: pd.DataFrame, arm: str = "S=s") -> pd.DataFrame:
    """Per collective motion v (:func:`experiments.placement_bound.collective_motions`):
    the bound's sd along v and the Monte Carlo RMS of vᵀe over the trials, mm."""
    g = mc[mc["arm"] == arm].sort_values(["trial", "translation"])
    E = np.column_stack([g["ex_mm"], g["ey_mm"]]).reshape(g["trial"].nunique(), -1)
    return pd.DataFrame([{"motion": k, "bound_sd_mm": math.sqrt(v @ b.C_off @ v),
                          "mc_rms_mm": math.sqrt(np.mean((E @ v) ** 2))}
                         for k, v in pb.collective_motions(P).items()])


def _f(v, d=4):
    return f"{v:.{d}f}"


def report(tab: pd.DataFrame, checks: list, weak: pd.DataFrame, motions: pd.DataFrame,
           how: str) -> str:
    """The Markdown of :func:`design_table`, the Monte Carlo ``checks`` (``[(design,
    bound, mc_summary)]``, the issue's first), the issue design's least-seen
    eigen-directions ``weak`` (:func:`experiments.placement_bound.weak_directions`) and
    ``motions`` (:func:`motion_errors`)."""
    d0, b0, m0 = checks[0]
    lines = ["# The offsets' information bound: why 0.1 mm RMS is out of reach at 0.3 mm, "
             "and which design reaches it", "", how, "",
             f"## The issue's design: bound {_f(b0.rms_mm)} mm, gauge floor "
             f"{_f(b0.floor_rms_mm)} mm", "",
             f"Bayesian Cramér–Rao bound on the offsets' RMS error (zigzag, n = 7 parallel "
             f"translations, S = s = {d0.S_mm:g} mm, σ = {d0.sigma_px:g} px): "
             f"{_f(b0.rms_mm)} mm from the Fisher information; the fit's own covariance at "
             f"the truth gives {_f(tab['fit_mm'].iloc[0])} mm. As σ → 0 (perfect pixels) it "
             f"tends to {_f(b0.floor_rms_mm)} mm: F's null space has dimension "
             f"{b0.null_dim} (the gauge: a common shift in X and Y and a common rotation of "
             f"cameras and placements together change no pixel), along which the posterior "
             f"is the prior. The floor is above {TARGET_MM:g} mm, so **no estimator reaches "
             f"the target on this design, at any pixel noise**; its common shift alone is "
             f"S / √n = {_f(d0.S_mm / math.sqrt(7))} mm.", "",
             "Monte Carlo (RMS ± standard error over trials; the fit's own RMS σ; RMS over "
             "the bound):", "",
             "| design | arm | trials | RMS error (mm) | ± SE | fit's σ (mm) | bound (mm) "
             "| RMS / bound | ± SE |", "|---|---|---|---|---|---|---|---|---|"]
    for d, b, m in checks:
        lines += [f"| {d.label} | {r['arm']} | {int(r['trials'])} | {_f(r['rms_mm'])} | "
                  f"{_f(r['se_mm'])} | {_f(r['fit_mm'])} | {_f(b.rms_mm)} | "
                  f"{r['ratio']:.3f} | {r['ratio_se']:.3f} |" for _, r in m.iterrows()]
    lines += ["", "The least-seen directions of the issue's design (eigenvectors of the "
              "bound's offsets block, largest sd first; the share cos² of each in the "
              "best-matching collective motion of all translations, c_t the centres less "
              "their mean, and in the span of shift X, shift Y, rotation, scale Y and "
              "shear X):", "",
              "| rank | sd (mm) | sd / S | best match | its share | share in the five |",
              "|---|---|---|---|---|---|"]
    lines += [f"| {int(r['rank'])} | {_f(r['sd_mm'])} | {r['sd_over_S']:.3f} | {r['best']} | "
              f"{r['best_share']:.3f} | {r['weak_five_share']:.3f} |"
              for _, r in weak.iterrows()]
    tr = float(np.trace(b0.C_off))
    top = float(np.sum(weak["sd_mm"].iloc[:5] ** 2))
    lines += ["", f"The five largest carry {100 * top / tr:.1f} % of tr C_off "
              f"({_f(tr, 5)} mm²). Ranks 1–2 are a common shift (any two orthogonal "
              "combinations of X and Y: their sd is equal); ranks 3–4 a shear of X (dx ∝ c_y) "
              "and a scale of Y (dy ∝ c_y): with every target along X the rigid rows say "
              "nothing of how the rows sit against each other in Y or slide along X in "
              "proportion to Y beyond what Eq. 7's lens terms see; rank 5 is mostly a bend "
              "of X (dx ∝ c_y²).", "",
              "Along each named motion v (unit vector over the 14 offsets): the bound's sd "
              "√(vᵀ C_off v) and the Monte Carlo RMS of vᵀ(estimate − true), told S = s:", "",
              "| motion | bound sd (mm) | / S | Monte Carlo RMS (mm) |", "|---|---|---|---|"]
    lines += [f"| {r['motion']} | {_f(r['bound_sd_mm'])} | {r['bound_sd_mm'] / d0.S_mm:.3f} | "
              f"{_f(r['mc_rms_mm'])} |" for _, r in motions.iterrows()]
    lines += ["", "## What changes it: the bound per design", "",
              f"One change at a time from the issue's design (S = s, σ as given; rows "
              f"\"n in\": the zigzag's rows that far inside the field's Y edges; rotated: "
              f"translation t's target turned by ±φ, alternating). Reach: bound ≤ "
              f"{TARGET_MM:g} mm. Gap: the least pixel distance between two rods of one "
              "translation in either camera (`linescan plan` asks ≥ 10 px so that no rod hides "
              "another). The five weak sd: the largest five eigen-sd of the bound, mm.", "",
              "| design | n | S (mm) | σ (px) | bound (mm) | fit's covariance (mm) | σ → 0 "
              "floor (mm) | null dim | gap (px) | reach | five weak sd (mm) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['label']} | {int(r['n'])} | {r['S_mm']:g} | {r['sigma_px']:g} | "
              f"{_f(r['rms_mm'])} | {_f(r['fit_mm'])} | {_f(r['floor_mm'])} | "
              f"{int(r['null_dim'])} | {r['gap_px']:.1f} | {'yes' if r['reach'] else 'no'} | "
              f"{' / '.join(f'{v:.3f}' for v in r['weak_sd_mm'])} |" for _, r in tab.iterrows()]
    return "\n".join(lines + [""])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200, help="Monte Carlo trials, issue design")
    ap.add_argument("--design-trials", type=int, default=100,
                    help="Monte Carlo trials of each checked design (told S = s)")
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--report", default=None, help="folder: writes placement_bound.md there")
    a = ap.parse_args(argv)
    if a.trials < 2 or a.design_trials < 0:
        print("error: --trials must be >= 2 and --design-trials >= 0", file=sys.stderr)
        return 2
    c0 = time.process_time()
    tab = design_table()
    c1 = time.process_time()
    b0, P0 = bound_of(DESIGNS[0])
    mc0 = monte_carlo(DESIGNS[0], a.trials, a.seed, 0)
    checks = [(DESIGNS[0], b0, mc_summary(mc0, b0.rms_mm))]
    c2 = time.process_time()
    if a.design_trials >= 2:
        for i in CHECKED:
            b, _ = bound_of(DESIGNS[i])
            mc = monte_carlo(DESIGNS[i], a.design_trials, a.seed, i, arms=("S=s",))
            checks.append((DESIGNS[i], b, mc_summary(mc, b.rms_mm)))
    c3 = time.process_time()
    cmd = (f"python -m experiments.placement_bound_study --trials {a.trials} --design-trials "
           f"{a.design_trials} --seed {a.seed}" + (f" --report {a.report}" if a.report else ""))
    how = (f"Made by `{cmd}`: the bound of `experiments.placement_bound` (Van Trees' Bayesian "
           "Cramér–Rao bound, the Fisher information from central differences of "
           "`calib.model.project` at Table 1's cameras and the prior's mean, the cameras "
           "without prior) beside the covariance `calibrate(method=\"wang2022p\")` reports on "
           f"noise-free data of each design (CPU {c1 - c0:.0f} s for the design table); Monte "
           f"Carlo: analytic trials (`experiments.trial.analytic_data`, seed {a.seed}, "
           "`point` = the design's index in `DESIGNS`), the true placements d ~ N(0, s² I), "
           "ψ ~ N(0, (s/350 mm)²), wang2022p told S = s or estimating it (auto); CPU "
           f"{c2 - c1:.0f} s for the issue's design, {c3 - c2:.0f} s for the others (told S "
           "only). Analytic data see no occlusion: the gap column says where a rod would hide "
           "another.")
    text = report(tab, checks, pb.weak_directions(b0, P0), motion_errors(mc0, b0, P0), how)
    if a.report:
        write_atomic(Path(a.report) / "placement_bound.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
