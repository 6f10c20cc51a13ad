"""RMS against the truth with the map's placement errors: wang2022, ma2014, wang2022p.

SYNOPSIS::

    .venv/bin/python -m experiments.placement_study --trials 50 --seed 15 \
        --rendered-trials 6 --spp 64 --corrected --report reports   # reports/placement.*
    from experiments.placement_study import placement_table, offset_recovery, exact_map_cost
    table = placement_table(errors_mm=(0.0, 0.1, 0.3, 0.5), trials=50, seed=15)
    rec = offset_recovery(0.3, trials=200, seed=15)    # estimated vs true offsets
    cost = exact_map_cost((0.05, 0.1, 0.5), trials=50)  # an exact map, a stated tolerance
    rendered = aggregate(rendered_rows((0.0, 0.3), trials=4, spp=64))   # rendered arm

Analytic data (:func:`experiments.trial.analytic_data`: exact projection of the rods
*as built*, the map's ``X_w, Y_w`` in the table, N(0, σ²) px): each placement of each
method's protocol stands off its map by ``d ~ N(0, s² I)`` and, with
``rot_consistent``, a rotation ``ψ ~ N(0, (s / L)²)`` about its centre (L = 350 mm,
half the 8-rod target: the prior of :mod:`calib.placement_fit`), drawn by
:meth:`sim.as_built.AsBuilt.place`
(the rig's ``[tolerances] map_placement_mm``, ``map_placement_rot_deg``). ``wang2022p`` is told the
true tolerance (``placement_sigma_mm = s``; at s = 0 its default, now ``"auto"``). Every arm is
scored by :func:`experiments.trial.evaluate`, the code path of ``linescan reproduce``.
The rendered arm (:func:`rendered_rows`) renders the default rig with the same two
tolerances (:func:`experiments.rendered.rendered_data`: drawn as built, detected with
what the user knows), σ from the residuals; ``--corrected``: bias-corrected arms too.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from calib.fileio import write_atomic

from . import protocol, trial

#: Half-length of the paper's target (8 rods, 100 mm apart), mm: the rotation's lever arm.
HALF_LENGTH_MM = 0.5 * (protocol.RODS - 1) * protocol.SPACING_MM
#: Detection noise of the issue's targets, px (issue 15: "0.05 px detection noise").
SIGMA_PX = 0.05


def _rms(v) -> float:
    return math.sqrt(np.mean(np.asarray(v, float) ** 2))


def _rot_deg(s_mm: float, rot_consistent: bool) -> float:
    return math.degrees(s_mm / HALF_LENGTH_MM) if rot_consistent else 0.0


def trial_rows(errors_mm=(0.0, 0.1, 0.3, 0.5), trials: int = 50, seed: int = 15,
               sigma_px: float = SIGMA_PX, rot_consistent: bool = True) -> pd.DataFrame:
    """One row per (placement error, trial, method): :func:`experiments.trial.evaluate`'s
    fields plus ``placement_mm`` and ``trial``. Seeds: :mod:`experiments.seeds` with
    ``point`` = the error's index."""
    rows = []
    for i, s in enumerate(errors_mm):
        for t in range(int(trials)):
            d = trial.analytic_data(protocol.DEFAULT_CAMERAS, sigma_px, seed, i, t,
                                    placement_mm=float(s),
                                    placement_rot_deg=_rot_deg(float(s), rot_consistent))
            r, _, _ = trial.evaluate(d, protocol.DEFAULT_CAMERAS, corrected=(False,))
            rows += [{**x, "placement_mm": float(s), "trial": t} for x in r]
    return pd.DataFrame(rows)


def placement_table(errors_mm=(0.0, 0.1, 0.3, 0.5), trials: int = 50, seed: int = 15,
                    sigma_px: float = SIGMA_PX, rot_consistent: bool = True) -> pd.DataFrame:
    """RMS of Table 2's errors against the truth per method and placement error, mm.

    Returns
    -------
    DataFrame
        ``placement_mm, method, rms_x_mm, rms_y_mm`` (root of the mean over trials of
        each trial's mean square error over the 21 points), ``pred_x_mm, pred_y_mm``
        (the same of the predicted 1σ), ``ratio_x, ratio_y`` (this method over
        wang2022's), ``n_ok`` (trials that calibrated).
    """
    return aggregate(trial_rows(errors_mm, trials, seed, sigma_px, rot_consistent))


def aggregate(df: pd.DataFrame) -> pd.DataFrame:
    """:func:`placement_table`'s columns (plus ``rms_x_map_mm, rms_y_map_mm``: against
    the map's test points) from per-trial rows (:func:`trial_rows`, :func:`rendered_rows`)."""
    ok = df[df["status"] == "ok"]
    g = ok.groupby(["placement_mm", "method"], sort=False)
    cols = {**{c: c for c in ("rms_x_mm", "rms_y_mm", "rms_x_map_mm", "rms_y_map_mm")},
            "pred_x_mm": "pred_sigma_x_mm", "pred_y_mm": "pred_sigma_y_mm"}
    out = pd.DataFrame({k: g[v].apply(_rms) for k, v in cols.items()})
    out = out.assign(n_ok=g.size()).reset_index()
    ref = out.set_index(["placement_mm", "method"])    # corrected arms: over wang2022's
    base = [trial.arm_label("wang2022", m.endswith(" corrected")) for m in out["method"]]
    for a in ("x", "y"):
        out[f"ratio_{a}"] = out[f"rms_{a}_mm"].to_numpy() / np.array(
            [ref.loc[(v, b), f"rms_{a}_mm"] for v, b in zip(out["placement_mm"], base)])
    return out


def rendered_rows(errors_mm=(0.0, 0.1, 0.3, 0.5), trials: int = 4, seed: int = 15,
                  spp: int = 64, rig=None, rot_consistent: bool = True,
                  corrected=(False,)) -> pd.DataFrame:
    """:func:`trial_rows` on rendered data (:func:`experiments.rendered.rendered_data`).

    Parameters
    ----------
    errors_mm : sequence of float
        Placement σ s per level, mm (the rig's ``[tolerances] map_placement_mm``; the
        rotation's ``map_placement_rot_deg`` = s / L in degrees, as analytic).
    trials, seed : int
        Trials per level; seeds :mod:`experiments.seeds` with ``point`` = the level's
        index, the renderer's seed drawn per trial (``vary_render_seed``, as
        ``linescan reproduce``).
    spp : int
        Samples per pixel.
    rig : calib.rig.Rig, optional
        The nominal rig (default ``scenes/default.toml``, every tolerance 0).
    corrected : sequence of bool
        Arms per method (:func:`experiments.trial.evaluate`); a corrected one is told what
        the user knows and labelled ``"<method> corrected"``.

    Returns
    -------
    DataFrame
        :func:`experiments.trial.evaluate`'s rows (σ estimated from the residuals) plus
        ``placement_mm`` and ``trial``.
    """
    from . import rendered

    base = rendered.load_rig() if rig is None else rig
    rows = []
    for i, s in enumerate(errors_mm):
        r_s = base.with_overrides({"tolerances": {
            "map_placement_mm": float(s),
            "map_placement_rot_deg": _rot_deg(float(s), rot_consistent)}})
        for t in range(int(trials)):
            d = rendered.rendered_data(r_s, spp, seed, i, t, vary_render_seed=True,
                                       illumination="rig" if any(corrected) else None)
            r, _, _ = trial.evaluate(d, protocol.DEFAULT_CAMERAS, corrected=corrected)
            rows += [{**x, "method": trial.arm_label(x["method"], x["corrected"]),
                      "placement_mm": float(s), "trial": t} for x in r]
    return pd.DataFrame(rows)


def offset_recovery(placement_mm: float = 0.3, trials: int = 200, seed: int = 15,
                    sigma_px: float = SIGMA_PX, rot_consistent: bool = True) -> pd.DataFrame:
    """Estimated against true placement offsets of ``wang2022p``, per trial and translation.

    Returns
    -------
    DataFrame
        ``trial, translation, dx_true_mm, dy_true_mm, dx_mm, dy_mm, sx_mm, sy_mm``
        (estimate and its σ, mm).
    """
    from calib.stereo import calibrate

    rows = []
    for t in range(int(trials)):
        d = trial.analytic_data(protocol.DEFAULT_CAMERAS, sigma_px, seed, 0, t,
                                placement_mm=placement_mm,
                                placement_rot_deg=_rot_deg(placement_mm, rot_consistent))
        draw = d.aux["placement_true"]["wang2022"]          # the trial's as-built offsets
        m = calibrate(d.obs["wang2022"], method="wang2022p", sigma_px=sigma_px,
                      placement_sigma_mm=placement_mm)
        b = m.fit_info["placement"]
        est, sd = np.asarray(b["offset_mm"]), np.asarray(b["offset_sigma_mm"])
        rows.append(pd.DataFrame({"trial": t, "translation": b["translations"],
                                  "dx_true_mm": draw["dx_mm"], "dy_true_mm": draw["dy_mm"],
                                  "dx_mm": est[:, 0], "dy_mm": est[:, 1],
                                  "sx_mm": sd[:, 0], "sy_mm": sd[:, 1]}))
    return pd.concat(rows, ignore_index=True)


def gauge_free(rec: pd.DataFrame) -> np.ndarray:
    """The offsets' errors with each trial's collective motion removed, mm, (2 · rows,).

    The pixels barely see a common motion of every placement: a shift in X and in Y,
    and, the placements being parallel, a shear ``dx ∝ c_y`` and a scale in Y
    ``dy ∝ c_y`` (with the rotation's ``dy ∝ c_x``). Per trial, the least-squares fit of
    those five to the errors (``dx: 1, c_y``; ``dy: 1, c_y, c_x``; centres of the zigzag's
    rows) is removed: what is left is what the cameras say about the map."""
    target = protocol.calibration_points("wang2022")
    c = target.groupby("translation")[["X_w", "Y_w"]].mean().to_numpy()
    out = []
    for _, g in rec.groupby("trial", sort=True):
        ex = (g["dx_mm"] - g["dx_true_mm"]).to_numpy()
        ey = (g["dy_mm"] - g["dy_true_mm"]).to_numpy()
        Ax = np.column_stack([np.ones(len(c)), c[:, 1]])
        Ay = np.column_stack([np.ones(len(c)), c[:, 1], c[:, 0]])
        out += [ex - Ax @ np.linalg.lstsq(Ax, ex, rcond=None)[0],
                ey - Ay @ np.linalg.lstsq(Ay, ey, rcond=None)[0]]
    return np.concatenate(out)


def exact_map_cost(stated_mm=(0.02, 0.05, 0.1, 0.2, 0.5), trials: int = 50, seed: int = 15,
                   sigma_px: float = SIGMA_PX) -> pd.DataFrame:
    """An exact map, a stated tolerance S: wang2022p's Table 2 RMS over wang2022's on the
    same data (``ratio_x``, ``ratio_y``), per S (``stated_mm``)."""
    from calib.stereo import calibrate

    from . import metrics
    rows = []
    for t in range(int(trials)):
        d = trial.analytic_data(protocol.DEFAULT_CAMERAS, sigma_px, seed, 0, t)
        p = metrics.measure_points(calibrate(d.obs["wang2022"], sigma_px=sigma_px),
                                   *d.u_test_px, d.points_mm, sigma_px)
        rows.append({"S_mm": 0.0, "trial": t, "sx": np.mean(p["dX"] ** 2),
                     "sy": np.mean(p["dY"] ** 2)})
        for S in stated_mm:
            m = calibrate(d.obs["wang2022"], method="wang2022p", sigma_px=sigma_px,
                          placement_sigma_mm=S)
            p = metrics.measure_points(m, *d.u_test_px, d.points_mm, sigma_px)
            rows.append({"S_mm": S, "trial": t, "sx": np.mean(p["dX"] ** 2),
                         "sy": np.mean(p["dY"] ** 2)})
    g = pd.DataFrame(rows).groupby("S_mm")[["sx", "sy"]].mean().pipe(np.sqrt)
    out = pd.DataFrame({"S_mm": g.index, "rms_x_mm": g["sx"].to_numpy(),
                        "rms_y_mm": g["sy"].to_numpy()})
    out["ratio_x"] = out["rms_x_mm"] / out["rms_x_mm"].iloc[0]
    out["ratio_y"] = out["rms_y_mm"] / out["rms_y_mm"].iloc[0]
    return out


def ordering(table: pd.DataFrame) -> dict:
    """Per (placement σ, axis "x"/"y"), the methods from the lowest RMS to the highest."""
    return {(s, a): tuple(g.sort_values(f"rms_{a}_mm")["method"])
            for s, g in table.groupby("placement_mm") for a in ("x", "y")}


def recovery_lines(rec: pd.DataFrame, placement_mm: float) -> list:
    """The recovered-vs-true offsets summary of :func:`report` (``placement_mm``: s, mm)."""
    ex, ey = rec["dx_mm"] - rec["dx_true_mm"], rec["dy_mm"] - rec["dy_true_mm"]
    e = np.concatenate([ex, ey])
    z = np.concatenate([ex / rec["sx_mm"], ey / rec["sy_mm"]])
    return [f"Recovered offsets (wang2022p told S = s = {placement_mm:g} mm, "
            f"{rec['trial'].nunique()} trials x {rec['translation'].nunique()} translations): "
            f"RMS(estimate − true) = {_rms(e):.4f} mm, {_rms(e) / placement_mm:.2f} of the "
            f"placement σ; RMS of (estimate − true) / posterior σ = {_rms(z):.3f}; RMS of the "
            f"true offsets {_rms(np.r_[rec['dx_true_mm'], rec['dy_true_mm']]):.4f} mm.",
            f"With each trial's collective motion removed (common shift, Y scale, X shear, "
            f"rotation: what the pixels barely see, `gauge_free`): RMS "
            f"{_rms(gauge_free(rec)):.4f} mm.", ""]


def _table_lines(table: pd.DataFrame, rendered) -> list:
    both = rendered is not None
    r_ix = rendered.set_index(["placement_mm", "method"]) if both else None
    lines = ["| placement σ (mm) | method | RMS X (mm) | RMS Y (mm) | pred. σ X | pred. σ Y "
             "| X / wang2022 | Y / wang2022 | trials |"
             + (" rendered RMS X (mm) | rendered RMS Y (mm) | X / wang2022 | Y / wang2022 "
                "| rendered trials |" if both else ""),
             "|---|---|---|---|---|---|---|---|---|" + ("---|---|---|---|---|" if both else "")]
    for _, r in table.iterrows():
        row = (f"| {r['placement_mm']:g} | {r['method']} | {r['rms_x_mm']:.4f} | "
               f"{r['rms_y_mm']:.4f} | {r['pred_x_mm']:.4f} | {r['pred_y_mm']:.4f} | "
               f"{r['ratio_x']:.3f} | {r['ratio_y']:.3f} | {int(r['n_ok'])} |")
        key = (r["placement_mm"], r["method"])
        if both and key in r_ix.index:
            q = r_ix.loc[key]
            row += (f" {q['rms_x_mm']:.4f} | {q['rms_y_mm']:.4f} | {q['ratio_x']:.3f} | "
                    f"{q['ratio_y']:.3f} | {int(q['n_ok'])} |")
        elif both:
            row += " – | – | – | – | 0 |"
        lines.append(row)
    tabs = [table] + ([rendered] if both else [])
    gap = max(float(np.nanmax(np.abs(t[f"rms_{a}_mm"] - t[f"rms_{a}_map_mm"])))
              for t in tabs for a in ("x", "y"))
    lines += ["", f"Against the map's test points (`rms_x_map_mm`, `rms_y_map_mm`): the same "
              f"to {gap:.1e} mm, since only the calibration target's placements are off "
              f"(`test_placement_mm` = 0: the test rods stand where the map says).", ""]
    if both:
        corr = rendered["method"].str.endswith(" corrected")
        oa, orr = ordering(table), ordering(rendered[~corr])
        occ = ordering(rendered[corr].assign(method=rendered["method"].str[:-10]))
        lines += ["Ordering of the methods, lowest RMS first (rendered corrected: each "
                  "method's corrected arm):", "",
                  "| placement σ (mm) | axis | analytic | rendered | same | rendered corrected "
                  "| same |", "|---|---|---|---|---|---|---|"]
        yes = {True: "yes", False: "no"}
        lines += [f"| {s:g} | {a.upper()} | {' < '.join(oa[(s, a)])} | "
                  f"{' < '.join(orr.get((s, a), ()))} | {yes[oa[(s, a)] == orr.get((s, a))]} | "
                  f"{' < '.join(occ.get((s, a), ())) or '–'} | "
                  f"{yes[oa[(s, a)] == occ.get((s, a))] if occ else '–'} |" for s, a in oa]
        lines += ["", "Rendered, corrected arms (ratios over wang2022 corrected):", "",
                  "| placement σ (mm) | arm | RMS X (mm) | RMS Y (mm) | X / wang2022 corrected "
                  "| Y / wang2022 corrected | trials |", "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['placement_mm']:g} | {r['method']} | {r['rms_x_mm']:.4f} | "
                  f"{r['rms_y_mm']:.4f} | {r['ratio_x']:.3f} | {r['ratio_y']:.3f} | "
                  f"{int(r['n_ok'])} |" for _, r in rendered[corr].iterrows()] + [""]
    return lines


def report(table: pd.DataFrame, rec: pd.DataFrame, how: str, exact=None, rendered=None,
           placement_mm: float = 0.3) -> str:
    """The Markdown of :func:`placement_table` (and, given, the rendered table
    ``rendered`` of :func:`aggregate`), :func:`offset_recovery` at ``placement_mm`` and
    :func:`exact_map_cost`."""
    lines = [f"# The map's placement errors: RMS against the truth "
             f"({'analytic and rendered' if rendered is not None else 'analytic'})", "",
             how, ""]
    lines += _table_lines(table, rendered)
    lines += recovery_lines(rec, placement_mm)
    if exact is not None:
        lines += ["An exact map, wang2022p told a tolerance S (RMS over wang2022's on the same "
                  "data; S = 0 is wang2022):", "",
                  "| stated S (mm) | RMS X (mm) | RMS Y (mm) | X / wang2022 | Y / wang2022 |",
                  "|---|---|---|---|---|"]
        lines += [f"| {r['S_mm']:g} | {r['rms_x_mm']:.4f} | {r['rms_y_mm']:.4f} | "
                  f"{r['ratio_x']:.3f} | {r['ratio_y']:.3f} |" for _, r in exact.iterrows()]
        lines.append("")
    return "\n".join(lines)


def figure(table: pd.DataFrame, rendered, path) -> None:
    """RMS against the truth over the placement σ per method and axis: analytic solid,
    rendered (when given) markers. Writes the PNG ``path``."""
    from matplotlib.figure import Figure

    from calib.fileio import save_figure

    fig = Figure(figsize=(9, 3.8), layout="constrained")
    for k, a in enumerate(("x", "y")):
        ax = fig.add_subplot(1, 2, k + 1)
        for j, (m, g) in enumerate(table.groupby("method", sort=False)):
            ax.plot(g["placement_mm"], g[f"rms_{a}_mm"], "-", color=f"C{j}",
                    label=f"{m} analytic")
            for lab, mk in ((m, "o"), (f"{m} corrected", "s")):
                q = rendered[rendered["method"] == lab] if rendered is not None else ()
                if len(q):
                    ax.plot(q["placement_mm"], q[f"rms_{a}_mm"], mk, color=f"C{j}",
                            mfc="none" if mk == "s" else None, label=f"{lab} rendered")
        ax.set(xlabel="placement σ s (mm)", ylabel=f"RMS {a.upper()} against the truth (mm)",
               title=f"Table 2, {a.upper()}")
        ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    save_figure(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--errors-mm", type=float, nargs="+", default=[0.0, 0.1, 0.3, 0.5])
    ap.add_argument("--offsets-only", action="store_true",
                    help="no rotation in the true placements (default: ψ ~ N(0, (s/L)²))")
    ap.add_argument("--rendered-trials", type=int, default=0,
                    help="rendered trials per placement σ (default 0: analytic only)")
    ap.add_argument("--spp", type=int, default=64, help="samples per pixel (rendered)")
    ap.add_argument("--corrected", action="store_true", help="rendered: bias-corrected arms too")
    ap.add_argument("--out", default=None, help="Markdown file to write (default: print)")
    ap.add_argument("--report", default=None,
                    help="folder: writes placement.md and placement.png there")
    a = ap.parse_args(argv)
    if a.trials < 1 or a.rendered_trials < 0 or a.spp < 1:
        print("error: --trials and --spp must be >= 1, --rendered-trials >= 0", file=sys.stderr)
        return 2
    rc = not a.offsets_only
    c0 = time.process_time()
    table = placement_table(tuple(a.errors_mm), a.trials, a.seed, SIGMA_PX, rc)
    rec = offset_recovery(0.3, a.trials, a.seed, SIGMA_PX, rc)
    exact = exact_map_cost(trials=a.trials, seed=a.seed)
    c1 = time.process_time()
    rtab = None
    if a.rendered_trials > 0:
        rtab = aggregate(rendered_rows(tuple(a.errors_mm), a.rendered_trials, a.seed, a.spp,
                                       rot_consistent=rc,
                                       corrected=(False, True) if a.corrected else (False,)))
    c2 = time.process_time()
    cmd = (f"python -m experiments.placement_study --trials {a.trials} --seed {a.seed}"
           f"{' --offsets-only' if a.offsets_only else ''}"
           + (f" --rendered-trials {a.rendered_trials} --spp {a.spp}" if rtab is not None else "")
           + (" --corrected" if a.corrected and rtab is not None else "")
           + (f" --report {a.report}" if a.report else ""))
    how = (f"Made by `{cmd}`: Table 1's rig, n = 7 translations; analytic σ = {SIGMA_PX} px, "
           f"{a.trials} trials per row, CPU {c1 - c0:.0f} s (with the offsets and the exact "
           f"map below); rotation {'ψ ~ N(0, (s/L)²), L = 350 mm' if rc else 'none'}; "
           f"seed {a.seed}, level i's trials are `point` i of `experiments.seeds`; wang2022p "
           f"is told S = s (at s = 0 its default, S estimated: 'auto').")
    if rtab is not None:
        how += (f" Rendered (`experiments.rendered.rendered_data`, scenes/default.toml with "
                f"only the two placement tolerances set): {a.rendered_trials} trials per "
                f"level at {a.spp} spp, the renderer's seed per trial, σ estimated from the "
                f"residuals, {'uncorrected and corrected' if a.corrected else 'uncorrected'}; "
                f"CPU {c2 - c1:.0f} s. Every arm is scored by "
                f"`experiments.trial.evaluate`, the code path of `linescan reproduce`.")
    text = report(table, rec, how, exact, rtab)
    if a.report:
        write_atomic(Path(a.report) / "placement.md", text)
        figure(table, rtab, Path(a.report) / "placement.png")
    if a.out:
        write_atomic(a.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
