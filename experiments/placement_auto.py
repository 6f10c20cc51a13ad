"""The placement prior's S estimated from the data (``placement_sigma_mm="auto"``) against a
stated S: RMS against the truth, the exact map's cost, the offsets, predicted σ.

SYNOPSIS::

    .venv/bin/python -m experiments.placement_auto --trials 100 --calib-trials 200 \
        --seed 15 --report reports                       # reports/placement_auto.md
    from experiments.placement_auto import auto_rows, calibration_check
    rows, offsets = auto_rows(errors_mm=(0.0, 0.1, 0.3, 0.5), trials=50, seed=15)
    check = calibration_check(0.3, trials=200, seed=1515)  # RMS / predicted σ

The data are :mod:`experiments.placement_study`'s (analytic, Table 1's rig, σ = 0.05 px,
each placement off its map by ``d ~ N(0, s² I)`` and ``ψ ~ N(0, (s / 350 mm)²)``; level
i's trials are ``point`` i of :mod:`experiments.seeds`). The arms, on each trial's same
tables: ``wang2022`` and ``ma2014``, and ``wang2022p`` told S = 0.5 mm (the stated
default), told the truth S = s (s > 0), and ``auto`` (:mod:`calib.placement_prior`).
Every arm is calibrated by :func:`calib.stereo.calibrate` and scored by
:func:`experiments.metrics.measure_points` and :func:`experiments.metrics.summarise`,
the code path of :func:`experiments.trial.evaluate`.

The predicted σ of ``auto`` is the model's own: the joint fit's covariance at Ŝ with
Kackar & Harville's term for Ŝ's uncertainty. Beside it, the plug-in covariance (Ŝ
taken as known): the same data calibrated with S stated as Ŝ (the same optimum, to the
Gauss–Newton tolerance), whose covariance has no such term.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from calib.fileio import write_atomic

from . import metrics, placement_study, protocol, trial

#: The ``wang2022p`` arms: label → S (mm, "auto", or None for "the truth s").
P_ARMS = {"wang2022p S=0.5": 0.5, "wang2022p S=s": None, "wang2022p auto": "auto"}


def _score(d, model, sigma_px):
    sigma = tuple(model.sigma_px) if sigma_px is None else sigma_px    # rendered: σ̂
    p = metrics.measure_points(model, *d.u_test_px, d.points_mm, sigma,
                               points_map_mm=d.points_map_mm)
    return p, metrics.summarise(model, p, d.true_cameras or protocol.DEFAULT_CAMERAS)


def _offsets(model, d, label, s, t):
    if "placement_true" not in d.aux:            # rendered: the truth is not in the data
        return None
    b = model.fit_info["placement"]
    draw = d.aux["placement_true"]["wang2022"]
    est, sd = np.asarray(b["offset_mm"]), np.asarray(b["offset_sigma_mm"])
    return pd.DataFrame({"placement_mm": s, "method": label, "trial": t,
                         "translation": b["translations"], "dx_true_mm": draw["dx_mm"],
                         "dy_true_mm": draw["dy_mm"], "dx_mm": est[:, 0], "dy_mm": est[:, 1],
                         "sx_mm": sd[:, 0], "sy_mm": sd[:, 1]})


def trial_arms(d, s: float, t: int, sigma_px: float = placement_study.SIGMA_PX,
               plug_in: bool = False):
    """One trial's rows (``method``, ``status``, :func:`experiments.metrics.summarise`'s
    fields, ``S_mm`` and ``redundancy`` for the wang2022p arms) and the wang2022p arms'
    offsets (:func:`experiments.placement_study.offset_recovery`'s columns). With
    ``plug_in`` also ``"wang2022p auto plug-in"``: S stated as the auto arm's Ŝ."""
    from calib.errors import LinescanError
    from calib.stereo import calibrate

    rows, offs = [], []
    for method in ("wang2022", "ma2014"):
        m = calibrate(d.obs[method], method=method, sigma_px=sigma_px)
        rows.append({"method": method, "status": "ok", **_score(d, m, sigma_px)[1]})
    arms = [(k, v if v is not None else s) for k, v in P_ARMS.items() if v is not None or s > 0]
    for label, S in arms:
        try:
            m = calibrate(d.obs["wang2022p"], method="wang2022p", sigma_px=sigma_px,
                          placement_sigma_mm=S)
        except LinescanError as exc:
            rows.append({"method": label, "status": type(exc).__name__})
            continue
        b = m.fit_info["placement"]
        extra = {"S_mm": b["prior_sigma_mm"], "redundancy": b["prior_redundancy"],
                 "at_floor": b.get("prior_sigma_bound") == "floor"}
        rows.append({"method": label, "status": "ok", **extra, **_score(d, m, sigma_px)[1]})
        offs.append(_offsets(m, d, label, s, t))
        if plug_in and S == "auto":
            mp = calibrate(d.obs["wang2022p"], method="wang2022p", sigma_px=sigma_px,
                           placement_sigma_mm=b["prior_sigma_mm"])
            lab = "wang2022p auto plug-in"
            rows.append({"method": lab, "status": "ok", **extra, **_score(d, mp, sigma_px)[1]})
            offs.append(_offsets(mp, d, lab, s, t))
    return ([{**r, "placement_mm": float(s), "trial": t} for r in rows],
            [o for o in offs if o is not None])


def _data(s, seed, point, t, sigma_px):
    rot_deg = math.degrees(float(s) / placement_study.HALF_LENGTH_MM)
    d = trial.analytic_data(protocol.DEFAULT_CAMERAS, sigma_px, seed, point, t,
                            placement_mm=float(s), placement_rot_deg=rot_deg)
    return dataclasses.replace(d, placement_sigma_mm=None)


def auto_rows(errors_mm=(0.0, 0.1, 0.3, 0.5), trials: int = 50, seed: int = 15,
              sigma_px: float = placement_study.SIGMA_PX, plug_in: bool = False, point0: int = 0):
    """:func:`trial_arms` over levels (level i: ``point`` = ``point0`` + i) and trials.
    Returns ``(rows, offsets)`` as DataFrames."""
    rows, offs = [], []
    for i, s in enumerate(errors_mm):
        for t in range(int(trials)):
            r, o = trial_arms(_data(s, seed, point0 + i, t, sigma_px), float(s), t, sigma_px,
                              plug_in)
            rows += r
            offs += o
    return pd.DataFrame(rows), pd.concat(offs, ignore_index=True)


def rendered_rows(errors_mm=(0.0, 0.1, 0.3, 0.5), trials: int = 6, seed: int = 15,
                  spp: int = 64, corrected: bool = False):
    """:func:`auto_rows` on rendered data, σ estimated from the residuals: the default rig
    with the two placement tolerances set, rendered and detected by
    :func:`experiments.rendered.rendered_data` (the data of
    :func:`experiments.placement_study.rendered_rows`: the same renders). ``corrected``:
    also each method's bias-corrected arm at its default (wang2022p: S estimated), by
    :func:`experiments.trial.evaluate` (``"<method> corrected"``, wang2022p's labelled
    ``"wang2022p auto corrected"``, with its ``S_mm``, ``redundancy``, ``at_floor``)."""
    from . import rendered

    base = rendered.load_rig()
    rows = []
    for i, s in enumerate(errors_mm):
        r_s = base.with_overrides({"tolerances": {
            "map_placement_mm": float(s),
            "map_placement_rot_deg": math.degrees(float(s) / placement_study.HALF_LENGTH_MM)}})
        for t in range(int(trials)):
            d = rendered.rendered_data(r_s, spp, seed, i, t, vary_render_seed=True,
                                       illumination="rig" if corrected else None)
            d = dataclasses.replace(d, placement_sigma_mm=None)
            rows += trial_arms(d, float(s), t, None)[0]
            if corrected:
                rows += _corrected_rows(d, float(s), t)
    return pd.DataFrame(rows), pd.DataFrame(columns=["placement_mm"])


def _corrected_rows(d, s, t):
    rc, _, models = trial.evaluate(d, protocol.DEFAULT_CAMERAS, corrected=(True,))
    out = []
    for r in rc:
        r = {k: v for k, v in r.items() if k != "corrected"}
        m = models.get((r["method"], True))
        if r["method"] == "wang2022p":
            r["method"] = "wang2022p auto"
            if m is not None:
                b = m.fit_info["placement"]
                r.update(S_mm=b["prior_sigma_mm"], redundancy=b["prior_redundancy"],
                         at_floor=b.get("prior_sigma_bound") == "floor")
        out.append({**r, "method": trial.arm_label(r["method"], True), "placement_mm": s,
                    "trial": t})
    return out


#: The three methods at their defaults (wang2022p: ``auto``), compared across data.
DEFAULT_ARMS = {"wang2022": "wang2022", "ma2014": "ma2014", "wang2022p auto": "wang2022p"}


def _default_arms(rows: pd.DataFrame, corrected: bool) -> pd.DataFrame:
    lab = {trial.arm_label(k, corrected): v for k, v in DEFAULT_ARMS.items()}
    ok = rows[(rows["status"] == "ok") & rows["method"].isin(lab)]
    return ok.assign(method=ok["method"].map(lab))


def ordering_lines(analytic: pd.DataFrame, rendered: pd.DataFrame) -> list:
    """The three methods at their defaults (:data:`DEFAULT_ARMS`) ordered by Table 2's RMS,
    lowest first, per level and axis: analytic (per-trial rows of :func:`auto_rows`),
    rendered uncorrected and rendered corrected (of :func:`rendered_rows`); where the
    rendered order differs, each pair it swaps, ``b < a``, with the paired difference of
    the trials' mean squares MS(a) − MS(b), mean ± SE (mm²), and z = mean / SE (z < 2:
    the swap is not resolved by the trials)."""
    oa = placement_study.ordering(placement_study.aggregate(_default_arms(analytic, False)))
    lines = ["| placement σ s (mm) | axis | analytic | rendered | same | rendered corrected "
             "| same | swapped pairs b < a, rendered: MS(a) − MS(b) (mm², paired, ± SE; z) |",
             "|---" * 8 + "|"]
    for (s, a), order_a in oa.items():
        cells, notes = [], []
        for corr in (False, True):
            g = _default_arms(rendered[rendered["placement_mm"] == s], corr)
            if g.empty:
                cells += ["–", "–"]
                continue
            o = placement_study.ordering(placement_study.aggregate(g)).get((s, a), ())
            cells += [" < ".join(o), "yes" if o == order_a else "no"]
            ms = g.pivot_table(index="trial", columns="method", values=f"rms_{a}_mm") ** 2
            for i, m1 in enumerate(order_a):
                for m2 in order_a[i + 1:]:
                    if m1 in o and m2 in o and o.index(m1) > o.index(m2):
                        dlt = (ms[m1] - ms[m2]).dropna()
                        se = dlt.std(ddof=1) / math.sqrt(len(dlt))
                        notes.append(f"{'corr. ' if corr else ''}{m2} < {m1}: "
                                     f"{dlt.mean():+.3g} ± {se:.2g} (z {dlt.mean() / se:.1f})")
        lines.append(f"| {s:g} | {a.upper()} | {' < '.join(order_a)} | {' | '.join(cells)} | "
                     f"{'; '.join(notes) or '–'} |")
    return lines + [""]


def summary_lines(analytic: pd.DataFrame, rendered: pd.DataFrame) -> list:
    """Table 2's RMS against the truth, X / Y (mm), of the three methods at their defaults
    (:data:`DEFAULT_ARMS`) per level: analytic, rendered, rendered corrected."""
    arms = [_default_arms(analytic, False)] + [_default_arms(rendered, c) for c in (0, 1)]
    tabs = [None if a.empty else placement_study.aggregate(a).set_index(
        ["placement_mm", "method"]) for a in arms]
    lines = ["| placement σ s (mm) | method | analytic X | analytic Y | rendered X | rendered Y "
             "| rendered corrected X | rendered corrected Y |", "|---" * 8 + "|"]
    for (s, m), _ in tabs[0].iterrows():
        cells = [f"{t.loc[(s, m), 'rms_x_mm']:.4f} | {t.loc[(s, m), 'rms_y_mm']:.4f}"
                 if t is not None and (s, m) in t.index else "– | –" for t in tabs]
        lines.append(f"| {s:g} | {m} | {' | '.join(cells)} |")
    return lines + [""]


def table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per level and arm: :func:`experiments.placement_study.aggregate`'s columns (ratios
    over wang2022's on the same trials), plus the mean and RMS of Ŝ, the share at the
    floor and the mean redundancy (wang2022p arms)."""
    out = placement_study.aggregate(rows)
    ok = rows[rows["status"] == "ok"]
    if "S_mm" in ok:
        g = ok.groupby(["placement_mm", "method"], sort=False)
        extra = pd.DataFrame({"S_mean_mm": g["S_mm"].mean(), "S_rms_mm": g["S_mm"].apply(
            lambda v: math.sqrt(np.mean(np.asarray(v, float) ** 2))),
            "floor_share": g["at_floor"].mean(), "redundancy": g["redundancy"].mean()})
        out = out.merge(extra.reset_index(), on=["placement_mm", "method"], how="left")
    return out


def offset_lines(offs: pd.DataFrame, s: float) -> list:
    """Per wang2022p arm at level ``s``: the offsets' RMS error, raw and with each trial's
    collective motion removed (:func:`experiments.placement_study.gauge_free`), and the
    RMS of error / posterior σ."""
    lines = ["| arm | RMS(estimate − true) mm | / s | collective motion removed mm "
             "| RMS(error / σ) |", "|---|---|---|---|---|"]
    for label, g in offs[offs["placement_mm"] == s].groupby("method", sort=False):
        ex, ey = g["dx_mm"] - g["dx_true_mm"], g["dy_mm"] - g["dy_true_mm"]
        e = np.concatenate([ex, ey])
        z = np.concatenate([ex / g["sx_mm"], ey / g["sy_mm"]])
        rms = math.sqrt(np.mean(e ** 2))
        lines.append(f"| {label} | {rms:.4f} | {rms / s:.3f} | "
                     f"{math.sqrt(np.mean(placement_study.gauge_free(g) ** 2)):.4f} | "
                     f"{math.sqrt(np.mean(z ** 2)):.3f} |")
    return lines + [""]


def calibration_check(placement_mm: float = 0.3, trials: int = 200, seed: int = 1515,
                      sigma_px: float = placement_study.SIGMA_PX) -> pd.DataFrame:
    """RMS / predicted σ of Table 2's X and Y and of the offsets over ``trials`` trials at
    s = ``placement_mm``, for ``wang2022p auto`` (its own covariance, with the term for
    Ŝ's uncertainty) and its plug-in (S stated as Ŝ), and ``wang2022p S=s``.

    Returns
    -------
    DataFrame
        ``method, ratio_x, ratio_y, ratio_offsets, S_mean_mm, S_rms_mm, trials``.
    """
    rows, offs = auto_rows((placement_mm,), trials, seed, sigma_px, plug_in=True)
    ok = rows[rows["status"] == "ok"]
    out = []
    for label in ("wang2022p auto", "wang2022p auto plug-in", "wang2022p S=s"):
        g, o = ok[ok["method"] == label], offs[offs["method"] == label]
        z = np.concatenate([(o["dx_mm"] - o["dx_true_mm"]) / o["sx_mm"],
                            (o["dy_mm"] - o["dy_true_mm"]) / o["sy_mm"]])
        out.append({"method": label, **{f"ratio_{a}": math.sqrt(
            np.mean(g[f"rms_{a}_mm"] ** 2) / np.mean(g[f"pred_sigma_{a}_mm"] ** 2))
            for a in ("x", "y")}, "ratio_offsets": math.sqrt(np.mean(z ** 2)),
            "S_mean_mm": g["S_mm"].mean(), "S_rms_mm": math.sqrt(np.mean(g["S_mm"] ** 2)),
            "trials": len(g)})
    return pd.DataFrame(out)


def report(tab: pd.DataFrame, offs: pd.DataFrame, check, how: str,
           title: str = "") -> str:
    """The Markdown of :func:`table`, :func:`offset_lines` at 0.3 mm and
    :func:`calibration_check` (None: left out)."""
    lines = ["# The placement prior's S estimated from the data (`--placement-sigma-mm auto`)"
             + title, "", how, "",
             "| placement σ s (mm) | arm | RMS X (mm) | RMS Y (mm) | X / wang2022 "
             "| Y / wang2022 | pred. σ X | pred. σ Y | Ŝ mean (mm) | Ŝ RMS (mm) | Ŝ at floor "
             "| redundancy of 21 | trials |", "|---" * 13 + "|"]
    for _, r in tab.iterrows():
        p = r.get("S_mean_mm")
        tail = ("| – | – | – | – |" if p is None or not np.isfinite(p) else
                f"| {r['S_mean_mm']:.4f} | {r['S_rms_mm']:.4f} | {r['floor_share']:.2f} | "
                f"{r['redundancy']:.2f} |")
        lines.append(f"| {r['placement_mm']:g} | {r['method']} | {r['rms_x_mm']:.4f} | "
                     f"{r['rms_y_mm']:.4f} | {r['ratio_x']:.3f} | {r['ratio_y']:.3f} | "
                     f"{r['pred_x_mm']:.4f} | {r['pred_y_mm']:.4f} {tail} {int(r['n_ok'])} |")
    if (offs["placement_mm"] == 0.3).any():
        lines += ["", "Estimated offsets against the true ones at s = 0.3 mm:", ""]
        lines += offset_lines(offs, 0.3)
    if check is not None:
        lines += [f"RMS / predicted σ at s = 0.3 mm over {int(check['trials'].max())} trials "
                  "(Table 2's 21 points; the 7 offsets per axis):", "",
                  "| arm | X | Y | offsets | Ŝ mean (mm) | Ŝ RMS (mm) |", "|---" * 6 + "|"]
        lines += [f"| {r['method']} | {r['ratio_x']:.3f} | {r['ratio_y']:.3f} | "
                  f"{r['ratio_offsets']:.3f} | {r['S_mean_mm']:.4f} | {r['S_rms_mm']:.4f} |"
                  for _, r in check.iterrows()]
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--calib-trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--calib-seed", type=int, default=1515)
    ap.add_argument("--errors-mm", type=float, nargs="+", default=[0.0, 0.1, 0.3, 0.5])
    ap.add_argument("--rendered-trials", type=int, default=0,
                    help="instead: rendered trials per level (uncorrected, σ estimated), "
                         "written to placement_auto_rendered.md")
    ap.add_argument("--spp", type=int, default=64, help="samples per pixel (rendered)")
    ap.add_argument("--corrected", action="store_true",
                    help="rendered: each method's bias-corrected arm too (wang2022p: auto)")
    ap.add_argument("--analytic-trials", type=int, default=0,
                    help="rendered: also this many analytic trials per level (seed --seed), "
                         "for the ordering of the methods")
    ap.add_argument("--report", default=None, help="folder: writes placement_auto.md there")
    a = ap.parse_args(argv)
    if (a.trials < 1 or a.calib_trials < 0 or a.rendered_trials < 0 or a.spp < 1
            or a.analytic_trials < 0):
        print("error: --trials and --spp must be >= 1, --calib-trials, --rendered-trials and "
              "--analytic-trials >= 0", file=sys.stderr)
        return 2
    if a.rendered_trials:
        return _main_rendered(a)
    c0 = time.process_time()
    rows, offs = auto_rows(tuple(a.errors_mm), a.trials, a.seed)
    c1 = time.process_time()
    check = calibration_check(0.3, a.calib_trials, a.calib_seed) if a.calib_trials else None
    c2 = time.process_time()
    cmd = (f"python -m experiments.placement_auto --trials {a.trials} --calib-trials "
           f"{a.calib_trials} --seed {a.seed} --calib-seed {a.calib_seed}"
           + (f" --report {a.report}" if a.report else ""))
    how = (f"Made by `{cmd}`: analytic, Table 1's rig, n = 7 translations, σ = "
           f"{placement_study.SIGMA_PX} px (given to every arm), {a.trials} trials per level "
           f"(seed {a.seed}), rotation ψ ~ N(0, (s/L)²), L = 350 mm; CPU {c1 - c0:.0f} s; the "
           f"calibration check {a.calib_trials} trials at s = 0.3 mm (seed {a.calib_seed}), CPU "
           f"{c2 - c1:.0f} s. Ratios are over wang2022 on the same trials. `wang2022p S=s` is "
           "told the true s (absent at s = 0); `auto` estimates S by REML "
           "(`calib.placement_prior`); Ŝ at floor: the share of trials where Ŝ is at "
           "`AUTO_FLOOR_MM` (1 µm); redundancy: the pose priors' r = tr(I − CΛ), mean.")
    text = report(table(rows), offs, check, how)
    if a.report:
        write_atomic(Path(a.report) / "placement_auto.md", text)
    print(text)
    return 0


def _main_rendered(a) -> int:
    c0 = time.process_time()
    rows, offs = rendered_rows(tuple(a.errors_mm), a.rendered_trials, a.seed, a.spp,
                               a.corrected)
    c1 = time.process_time()
    ana = auto_rows(tuple(a.errors_mm), a.analytic_trials, a.seed)[0] if a.analytic_trials else None
    c2 = time.process_time()
    cmd = (f"python -m experiments.placement_auto --rendered-trials {a.rendered_trials} "
           f"--spp {a.spp} --seed {a.seed}" + (" --corrected" if a.corrected else "")
           + (f" --analytic-trials {a.analytic_trials}" if ana is not None else "")
           + (f" --report {a.report}" if a.report else ""))
    how = (f"Made by `{cmd}`: rendered (`experiments.rendered.rendered_data`, "
           f"scenes/default.toml with only the two placement tolerances set: the renders of "
           f"`experiments.placement_study --rendered-trials`), {a.rendered_trials} trials per "
           f"level at {a.spp} spp, the renderer's seed per trial, "
           f"{'uncorrected and corrected' if a.corrected else 'uncorrected'}, σ estimated from "
           f"the residuals by every arm; CPU {c1 - c0:.0f} s (renders cached). "
           "Arms as in `reports/placement_auto.md`"
           + ("; `<method> corrected`: `experiments.trial.evaluate`'s corrected arm at the "
              "method's default (wang2022p: S estimated), ratios over wang2022 corrected"
              if a.corrected else "") + ".")
    if ana is not None:
        how += (f" Analytic ordering: `auto_rows`, {a.analytic_trials} trials per level, seed "
                f"{a.seed} (the trials of `reports/placement_auto.md`), CPU {c2 - c1:.0f} s.")
    text = report(table(rows), offs, None, how, ", rendered")
    if ana is not None:
        text += "\n".join(["", "", "RMS against the truth (mm) of the three methods at their "
                           "defaults (wang2022p: auto; analytic σ = 0.05 px given, rendered σ "
                           "estimated):", ""] + summary_lines(ana, rows)
                          + ["Ordering of the three methods at their defaults, lowest RMS "
                             "first:", ""] + ordering_lines(ana, rows))
    if a.report:
        write_atomic(Path(a.report) / "placement_auto_rendered.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
