"""Per rod finish: Table 2's RMS uncorrected and corrected, the i.i.d. floor, the model residual.

SYNOPSIS::

    linescan sweep experiments/rod_surface.toml --out out/rod_surface
    python -m experiments.surface_floor out/rod_surface            # reports/rod_surface_summary.md

Reads a finished ``rod_surface`` sweep (:func:`experiments.sweep.load_results`) and, for
each of its points, redoes each rendered trial's detection from the render cache
(:func:`experiments.rendered.rendered_data` with the sweep's own seeds, so nothing is
rendered again when the sweep's renders are cached) to measure the random part of the
detected centres (:func:`experiments.corrected_accuracy.random_part_px`: each rod's spread
over the trials, pooled). The i.i.d. floor is wang2022 on analytic data at that σ
(:func:`experiments.corrected_accuracy.check`, 100 trials); the target (issue 16) is
wang2022's corrected rendered RMS within 15 % of it. The bias model's residual per finish
comes from ``reports/surface_validation.md``'s CSV (``--validation``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
#: Analytic trials of the floor (as ``linescan reproduce``'s corrected-accuracy check).
FLOOR_TRIALS = 100
#: The target: corrected RMS within this fraction of the floor.
WITHIN = 0.15


def finish_name(sweep: str, x: float) -> str:
    """The :data:`experiments.surface_validation.FINISHES` name of a sweep point (the
    config names each sub-sweep after its finish; its speckle arm adds ``_speckle``, and
    the model's residual against noise-free renders is the finish's own)."""
    return sweep.removesuffix("_speckle")


def floor_rows(sweep_dir, progress: bool = True) -> pd.DataFrame:
    """One row per sweep point: RMS X/Y (mm) of both methods, uncorrected and corrected;
    detection RMS (px); random σ (px); wang2022's analytic floor at it and the ratio."""
    from tqdm import tqdm

    from . import config as cfgmod
    from . import corrected_accuracy as ca
    from . import rendered
    from .sweep import load_results

    cfg = cfgmod.load_config(ROOT / "experiments" / "rod_surface.toml")
    res = load_results(sweep_dir)
    res = res[res["data"] == "rendered"]
    out = []
    points = cfg.points()
    for pt in tqdm(points, disable=not progress, desc="finishes"):
        rig = rendered.load_rig(overrides=pt.overrides)
        cameras = rig.cameras
        rows = res[res["point"] == pt.index]
        trials = sorted(rows["trial"].unique())
        obs = [ca.random_part_table(rendered.rendered_data(
            rig, spp=cfg.spp, seed=cfg.seed, point=pt.index, trial=int(t),
            vary_render_seed=cfg.vary_render_seed)) for t in trials]
        sigma = ca.random_part_px(obs)
        chk = ca.check(rows, cameras, rig.target.positions(), sigma, cfg.seed, FLOOR_TRIALS,
                       rig=rig)
        r = {"point": pt.sweep, "finish": finish_name(pt.sweep, pt.x), "trials": len(trials),
             "detection_rms_px": float(rows["detection_rms_px"].mean()),
             "random_sigma_px": sigma["sigma_px"]}
        ok = rows[rows["status"] == "ok"]
        for m in ("wang2022", "ma2014"):
            for corr in (False, True):
                q = ok[(ok["method"] == m) & (ok["corrected"].astype(bool) == corr)]
                for ax in ("x", "y"):
                    r[f"{m}_{'corr' if corr else 'unc'}_{ax}_mm"] = float(
                        q[f"rms_{ax}_mm"].mean()) if len(q) else math.nan
        for ax in ("x", "y"):
            a = chk["axes"][ax.upper()]
            r[f"floor_{ax}_mm"] = a["analytic_mean_mm"]
            r[f"ratio_{ax}"] = a["ratio"]
        out.append(r)
    return pd.DataFrame(out)


def model_residual(validation_csv) -> pd.DataFrame:
    """Per finish: the bias model's RMS and max of model - rendered over both cameras, px."""
    df = pd.read_csv(validation_csv)
    ok = df[df["found"] & ~df["flagged"] & np.isfinite(df["predicted_px"])]
    e = (ok["predicted_px"] - ok["rendered_px"]).abs()
    g = ok.assign(e=e).groupby("rig")["e"]
    return pd.DataFrame({"finish": g.size().index,
                         "model_rms_px": np.sqrt(g.apply(lambda v: float(np.mean(v ** 2)))).values,
                         "model_max_px": g.max().values})


def write(df: pd.DataFrame, path, argv) -> None:
    from calib.fileio import write_atomic

    head = ("| finish | trials | det. RMS (px) | random σ (px) | wang2022 X unc. / corr. (mm) | "
            "wang2022 Y unc. / corr. (mm) | ma2014 X unc. / corr. (mm) | "
            "ma2014 Y unc. / corr. (mm) | floor X / Y (mm) | corr./floor X / Y | "
            "model RMS / max (px) |")
    lines = ["# Rod surface finish: Table 2 per finish, the i.i.d. floor and the bias model", "",
             f"Made by `python -m experiments.surface_floor {' '.join(argv)}` from the "
             "`rod_surface` sweep (`experiments/rod_surface.toml`; its trials, spp and seeds "
             "in `reports/rod_surface.md`). RMS over Table 2's 21 points, mean over trials. "
             "Floor: wang2022 on analytic data with i.i.d. noise of the random σ (each "
             f"calibration rod's spread over the trials, pooled), {FLOOR_TRIALS} trials; "
             f"target: corrected within {WITHIN:.0%} of it. Model: the bias model minus "
             "4096- or 16384-spp renders (`reports/surface_validation.md`), both cameras. "
             "On glossy rods the renders' random part is not i.i.d. (`reports/random_part.md`): "
             "the floors per rod and on the rows kept, and the correction on an i.i.d. random "
             "part, are in `reports/glossy_correction*.md` (docs/findings.md §9).",
             "", head, "|" + "---|" * 11]

    def f(v, d=3):
        return "–" if not np.isfinite(v) else f"{v:.{d}f}"

    for r in df.itertuples():
        lines.append(
            f"| {r.point} | {r.trials} | {f(r.detection_rms_px)} | {f(r.random_sigma_px, 4)} | "
            f"{f(r.wang2022_unc_x_mm)} / {f(r.wang2022_corr_x_mm)} | "
            f"{f(r.wang2022_unc_y_mm)} / {f(r.wang2022_corr_y_mm)} | "
            f"{f(r.ma2014_unc_x_mm)} / {f(r.ma2014_corr_x_mm)} | "
            f"{f(r.ma2014_unc_y_mm)} / {f(r.ma2014_corr_y_mm)} | "
            f"{f(r.floor_x_mm)} / {f(r.floor_y_mm)} | {f(r.ratio_x, 2)} / {f(r.ratio_y, 2)} | "
            f"{f(r.model_rms_px)} / {f(r.model_max_px)} |")
    write_atomic(path, "\n".join(lines) + "\n")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sweep_dir")
    ap.add_argument("--validation", required=True,
                    help="CSV of experiments.surface_validation --csv")
    ap.add_argument("--out", default=str(ROOT / "reports" / "rod_surface_summary.md"))
    a = ap.parse_args(argv)
    from sim.mitsuba_env import configure_llvm_path
    configure_llvm_path()
    df = floor_rows(a.sweep_dir).merge(model_residual(a.validation), on="finish", how="left")
    with pd.option_context("display.width", 200, "display.precision", 3):
        print(df.to_string(index=False))
    write(df, a.out, argv)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
