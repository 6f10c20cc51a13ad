"""Parametrisation study: Eq. 14 as published against k0 fixed and u0 priors.

SYNOPSIS::

    .venv/bin/python -m experiments.parametrisation --trials 50 --rendered-trials 10
    # -> reports/parametrisation.md (--trials-csv PATH: every trial's row, ~1.6 MB)

Each trial's data is calibrated under every option of :data:`OPTIONS` by the same
API as ``linescan calibrate --parametrisation NAME`` (:func:`calib.stereo.calibrate`)
and scored on Table 2's 21 test points (:mod:`experiments.metrics`), so options
are compared on identical data (paired). Data:

* ``analytic``: Table 1's rig, exact projection + i.i.d. N(0, 0.43²) px
  (:func:`experiments.trial.analytic_data`, seeded per trial);
* ``analytic_k0=0``: the same with both cameras' true k0 set to 0, which
  isolates what fixing k0 costs in bias (none here) from what it saves in spread;
* ``analytic_noise-free``: σ = 0, one trial: what is left is an option's own bias;
* ``rendered``: the default rendered rig (:func:`experiments.rendered.rendered_data`
  with a render seed per trial, as ``linescan reproduce``; with its seed the renders
  come from the cache; 10 mm rods, no bias correction).

Reported per option: sd over trials of each parameter's error (estimate − truth)
and its mean (bias), Table-2 RMS X/Y (mean ± sd over trials) and the condition
number of the column-normalised normal matrix at the truth.
"""

from __future__ import annotations

import argparse
import io
import math

import numpy as np
import pandas as pd
from tqdm import tqdm

from calib.errors import LinescanError
from calib.fileio import write_atomic
from calib.model import FIELD_NAMES
from calib.parametrisation import parse
from calib.refine import residual_jacobian
from calib.stereo import calibrate

from . import metrics, protocol, trial

#: Options compared, Eq. 14 (the paper's, the default) first.
OPTIONS = ("eq14", "fix_k0", "u0_prior:5", "u0_prior:20", "u0_prior:50", "centre")
#: ``linescan reproduce``'s seed, so that rendered trials reuse its cached renders.
DEFAULT_SEED = 20220621
#: Parameters shown in the report's spread tables (the rest are in the CSV).
SHOWN = ("alpha_px", "u0_px", "theta_deg", "tx_mm", "tz_mm", "k0")


def evaluate_options(data, true_cameras, options=OPTIONS) -> list[dict]:
    """Calibrate one trial's wang2022 observations under each option and score it."""
    rows = []
    for name in options:
        base = {"option": name, "data": data.data}
        try:
            model = calibrate(data.obs["wang2022"], sigma_px=data.sigma_px,
                              parametrisation=name)
            sigma = data.sigma_px if data.sigma_px is not None else tuple(model.sigma_px)
            p = metrics.measure_points(model, *data.u_test_px, data.points_mm, sigma)
        except LinescanError as exc:
            rows.append({**base, "status": type(exc).__name__, "detail": str(exc)})
            continue
        pred = {f"pred_sd_cam{c.id}_{f}": float(np.sqrt(C[i, i]) * (180 / np.pi if i == 2 else 1))
                for c, C in zip(model.cameras, model.covariance)
                for i, f in enumerate(FIELD_NAMES)}
        rows.append({**base, "status": "ok", **metrics.summarise(model, p, true_cameras), **pred})
    return rows


def run(data: str, trials: int, seed: int = DEFAULT_SEED, options=OPTIONS, spp=None,
        progress: bool = True) -> pd.DataFrame:
    """All trials of one data kind: ``analytic``, ``analytic_k0=0``, ``analytic_noise-free``
    (σ = 0: what remains is each option's own bias) or ``rendered``."""
    if data == "rendered":
        from . import rendered

        rig = rendered.load_rig()
        cameras = rig.cameras

        def make(t):
            return rendered.rendered_data(rig, spp=spp, seed=seed, point=0, trial=t,
                                          vary_render_seed=True)
    else:
        cameras = protocol.DEFAULT_CAMERAS
        if data == "analytic_k0=0":
            cameras = tuple(c.replace(k0=0.0) for c in cameras)
        sigma = 0.0 if data == "analytic_noise-free" else protocol.SIGMA_PX

        def make(t):
            return trial.analytic_data(cameras, sigma, seed, 0, t)
    out = []
    for t in tqdm(range(trials), desc=f"parametrisation ({data})", unit="trial",
                  disable=not progress):
        out += [{"trial": t, **r, "data": data} for r in evaluate_options(make(t), cameras,
                                                                          options)]
    return pd.DataFrame(out)


def conditioning(cameras=protocol.DEFAULT_CAMERAS, options=OPTIONS,
                 sigma_px: float = protocol.SIGMA_PX) -> pd.DataFrame:
    """Condition number of each camera's column-normalised normal matrix at the truth.

    The noise-free calibration points of the wang2022 protocol; for a prior, its
    row enters with the weight it has in the fit (σ_px / σ_prior).
    """
    pts = protocol.calibration_points("wang2022")
    X, Y = pts["X_w"].to_numpy(float), pts["Y_w"].to_numpy(float)
    rows = []
    for name in options:
        par = parse(name)
        for cam in cameras:
            p = cam.to_vector()
            _, J = residual_jacobian(p, cam.sign, X, Y, np.zeros(X.size))
            red = par.reduced(p, cam.width_px, sigma_px, cam.sign)
            Jz = red.jacobian(J, red.start())
            s = np.linalg.svd(Jz / np.linalg.norm(Jz, axis=0), compute_uv=False)
            rows.append({"option": name, "camera": cam.id, "cond_JtJ": (s[0] / s[-1]) ** 2})
    return pd.DataFrame(rows)


def summarise_runs(rows: pd.DataFrame) -> pd.DataFrame:
    """Per data kind and option: RMS X/Y mean and sd, and sd and mean of every parameter error."""
    out = []
    for (data, name), g in rows.groupby(["data", "option"], sort=False):
        ok = g[g["status"] == "ok"]
        r = {"data": data, "option": name, "trials": len(g), "failed": len(g) - len(ok)}
        ref = rows[(rows["data"] == data) & (rows["option"] == OPTIONS[0])
                   & (rows["status"] == "ok")].set_index("trial")
        for c in ("rms_x_mm", "rms_y_mm"):       # paired: this option − Eq. 14, same trials
            d = (ok.set_index("trial")[c] - ref[c]).dropna()
            r[f"d_{c}_mean"] = float(d.mean())
            r[f"d_{c}_se"] = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan
        for c in ("rms_x_mm", "rms_y_mm", "pred_sigma_x_mm", "pred_sigma_y_mm"):
            r[f"{c}_mean"] = float(ok[c].mean())
            r[f"{c}_sd"] = float(ok[c].std(ddof=1))
        for k in (1, 2):
            for f in FIELD_NAMES:
                e = ok[f"err_cam{k}_{f}"]
                r[f"sd_cam{k}_{f}"], r[f"bias_cam{k}_{f}"] = float(e.std(ddof=1)), float(e.mean())
                # median: Eq. 14's own σ is huge in the few trials that sit in a flat spot
                r[f"pred_cam{k}_{f}"] = float(np.median(ok[f"pred_sd_cam{k}_{f}"]))
        out.append(r)
    return pd.DataFrame(out)


def _g(v) -> str:
    return "—" if not math.isfinite(v) else f"{v:.3g}"


def markdown(summary: pd.DataFrame, cond: pd.DataFrame, seed: int) -> str:
    """The report: RMS table, then per data kind and camera the parameter spread and bias."""
    lines = ["# Parametrisation study: Eq. 14 as published against k0 fixed and u0 priors", "",
             "Generated by `python -m experiments.parametrisation` (seed "
             f"{seed}); method and mechanism: docs/method.md, \"Parametrisation\". "
             "Options: `linescan calibrate --parametrisation NAME` (calib/parametrisation.py). "
             "Paired: every option fits the same data in each trial. sd and bias are over "
             "trials of (estimate − truth), predicted σ the median over trials of each fit's "
             "own 1σ (its covariance, linearised); θ in degrees.", "",
             "## Condition number of the column-normalised JᵀJ at the truth (Table 1 rig)", "",
             "| option | camera 1 | camera 2 |", "|---|---|---|"]
    for name, g in cond.groupby("option", sort=False):
        c = g.set_index("camera")["cond_JtJ"]
        lines.append(f"| {name} | {c[1]:.3g} | {c[2]:.3g} |")
    lines += ["", "## Table-2 RMS over the 21 test points (mean ± sd over trials), mm", "",
              "ΔRMS: this option − Eq. 14 on the same trials, mean ± its standard error.", "",
              "| data | option | trials | failed | RMS X | RMS Y | ΔRMS X | ΔRMS Y | "
              "predicted σX | predicted σY |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for _, r in summary.iterrows():
        lines.append(f"| {r['data']} | {r['option']} | {r['trials']} | {r['failed']} | "
                     f"{r['rms_x_mm_mean']:.4f} ± {r['rms_x_mm_sd']:.4f} | "
                     f"{r['rms_y_mm_mean']:.4f} ± {r['rms_y_mm_sd']:.4f} | "
                     f"{r['d_rms_x_mm_mean']:+.4f} ± {_g(r['d_rms_x_mm_se'])} | "
                     f"{r['d_rms_y_mm_mean']:+.4f} ± {_g(r['d_rms_y_mm_se'])} | "
                     f"{r['pred_sigma_x_mm_mean']:.4f} | {r['pred_sigma_y_mm_mean']:.4f} |")
    for data, g in summary.groupby("data", sort=False):
        for k in (1, 2):
            lines += ["", f"## Parameter spread, {data}, camera {k}: sd / predicted σ (bias)", "",
                      "| option | " + " | ".join(SHOWN) + " |",
                      "|---|" + "---|" * len(SHOWN)]
            for _, r in g.iterrows():
                cells = [f"{_g(r[f'sd_cam{k}_{f}'])} / {_g(r[f'pred_cam{k}_{f}'])} "
                         f"({_g(r[f'bias_cam{k}_{f}'])})"
                         for f in SHOWN]
                lines.append(f"| {r['option']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50, help="analytic trials (default 50)")
    ap.add_argument("--rendered-trials", type=int, default=0,
                    help="rendered trials (default 0: analytic only)")
    ap.add_argument("--spp", type=int, default=None, help="samples per pixel (rendered)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--out", default="reports/parametrisation.md")
    ap.add_argument("--trials-csv", default=None, help="also write every trial's row here")
    a = ap.parse_args(argv)
    parts = [run("analytic", a.trials, a.seed), run("analytic_k0=0", a.trials, a.seed),
             run("analytic_noise-free", 1, a.seed)]
    if a.rendered_trials > 0:
        parts.append(run("rendered", a.rendered_trials, a.seed, spp=a.spp))
    rows = pd.concat(parts, ignore_index=True)
    summary = summarise_runs(rows)
    if a.trials_csv:
        buf = io.StringIO()
        rows.to_csv(buf, index=False)
        write_atomic(a.trials_csv, buf.getvalue())
    write_atomic(a.out, markdown(summary, conditioning(), a.seed))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
