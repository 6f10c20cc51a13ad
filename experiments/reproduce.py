"""``linescan reproduce``: the paper's Tables 1 and 2 on our rig, with both methods.

SYNOPSIS::

    from experiments import reproduce
    summary = reproduce.run("reports", data="analytic", trials=20, seed=20220621)

Protocol (every default from the paper; see :mod:`experiments.protocol`):
Table 1's rig, n = 7 translations of the 8-rod target for ``wang2022``, one rod
at each of the 15 special locations for ``ma2014``, and Table 2's 21 test
points. ``data="analytic"`` observes by exact projection plus i.i.d. Gaussian
pixel noise σ = 0.43 px; ``data="rendered"`` renders, detects and measures line
images (:mod:`experiments.rendered`). The first trial in which every arm
calibrates fills the tables and figures (failures are counted and reported);
all trials give the spread of Table 2's RMS per arm and axis.

Arms (:mod:`experiments.trial`): both methods, each without and (rendered data)
with the detection-bias correction, told the rig's own lasers and rod diameter.
Rendered trials draw the renderer's Monte Carlo seed and the sensor noise per
trial, so the spread over trials holds both; nothing else varies between trials
(the rig, its misalignment, the lasers and the rod diameter are fixed).

Rendered runs also repeat the trials with the target at a second layout
(``compare_layout``, default the zigzag; :mod:`experiments.layouts` writes
``layouts.md``) and check the corrected accuracy against the analytic arm
(:mod:`experiments.corrected_accuracy`, ``corrected_accuracy.md``).
"""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from calib.errors import InputError
from calib.fileio import write_atomic
from calib.outputs import writes_one_set

from . import corrected_accuracy as ca
from . import layouts, protocol, reproduce_files, tables, trial, trial_pool

#: Paper's seed-free experiment: our default seed is the paper's publication date.
DEFAULT_SEED = 20220621
#: Trials per run: enough for a spread (sd of an RMS of 21 points to about ±16 %).
DEFAULT_TRIALS = 10
#: Samples per pixel of rendered lines (the renderer's own default is the reference).
DEFAULT_SPP = None


#: Packages of the renderer; without one of them ``data="auto"`` falls back to analytic.
RENDERER_PACKAGES = ("mitsuba", "drjit")


def missing_renderer() -> str | None:
    """The renderer package that is not installed (``mitsuba`` or ``drjit``), or None.

    Only a missing package counts: a renderer that is installed but broken raises its
    own error when used, rather than silently turning a run into analytic data. (Without a
    usable libLLVM, :func:`sim.mitsuba_env.choose_variant` falls back to ``scalar_rgb``
    with a warning; that still renders.)
    """
    import importlib.util

    for name in RENDERER_PACKAGES:
        if importlib.util.find_spec(name) is None:
            return name
    return None


def rendered_available() -> bool:
    """True when the renderer's packages are installed (:func:`missing_renderer`)."""
    return missing_renderer() is None


def _spread(rows: pd.DataFrame) -> pd.DataFrame:
    """sd over trials of each parameter estimate per arm (estimate − truth has the same sd)."""
    out = []
    ok = rows[rows["status"] == "ok"]
    for (method, corr), g in ok.groupby(["method", "corrected"]):
        for c in g.columns:
            if c.startswith("err_cam") and g[c].notna().sum() > 1:
                cam, name = int(c[7]), c[9:]
                out.append({"method": method, "corrected": bool(corr), "camera": cam,
                            "parameter": name, "sd_over_trials": float(g[c].std(ddof=1))})
        for k in (1, 2):
            if len(g) > 1:
                out.append({"method": method, "corrected": bool(corr), "camera": k,
                            "parameter": "rms_px",
                            "sd_over_trials": float(g[f"rms_px_cam{k}"].std(ddof=1))})
    return pd.DataFrame(out, columns=["method", "corrected", "camera", "parameter",
                                      "sd_over_trials"])


#: What the spread over trials includes (the reports say it under each error bar).
VARIANCE = {
    "rendered": ("sd over trials of the rendered rig; each trial draws its own renderer Monte "
                 "Carlo seed and sensor noise (shot, read, quantisation), and through them which "
                 "rods the detector drops. They do not include rig misalignment, errors in the "
                 "lasers or rod diameter the correction is told, or target manufacturing "
                 "errors: those are fixed at the rig's values in every trial."),
    "analytic": ("sd over trials of the i.i.d. Gaussian pixel noise (calibration and test "
                 "pairs) only; the rig is exact and fixed."),
}


def _check_counts(trials, seed, spp, compare_trials) -> None:
    if int(trials) < 1:
        raise InputError(f"--trials must be >= 1, got {trials}")
    if int(seed) < 0:
        raise InputError(f"--seed must be >= 0, got {seed}")
    if spp is not None and int(spp) < 1:
        raise InputError(f"--spp must be >= 1, got {spp}")
    if compare_trials is not None and int(compare_trials) < 1:
        raise InputError(f"--compare-trials must be >= 1, got {compare_trials}")


def _resolve_data(data: str) -> str:
    """``"rendered"`` or ``"analytic"``; ``"auto"`` renders when the renderer is installed."""
    if data == "auto":
        missing = missing_renderer()
        data = "rendered" if missing is None else "analytic"
        if missing is not None:
            print(f"linescan reproduce: the renderer is not installed (no module "
                  f"{missing!r}); using analytic observations", flush=True)
    if data not in ("rendered", "analytic"):
        raise InputError(f"--data must be rendered or analytic, got {data!r}")
    return data


def _results(plan: layouts.TrialPlan, data, rig_path, spp, seed, workers):
    """``(data, (rows, points, models))`` per job of ``plan``, in order (models None when
    computed in a worker)."""
    if data == "rendered":
        n = trial_pool.default_workers(len(plan.jobs)) if workers is None else int(workers)
        return trial_pool.evaluated_trials(rig_path, spp, seed,
                                           [(ov, t) for _, ov, t in plan.jobs], n)
    return ((d, trial.evaluate(d, plan.cameras)) for d in (
        trial.analytic_data(plan.cameras, protocol.SIGMA_PX, seed, 0, t, rig=plan.rig)
        for _, _, t in plan.jobs))


def _collect(results, plan: layouts.TrialPlan, first=None):
    """Trial rows (with ``layout``, ``trial``) of ``results`` = ``[(job, result), ...]``,
    the rig's own observations, and the shown trial ``(t, data, points, models)``: the
    first of the rig's own in which every arm calibrated (refitted here when it came from
    a worker: the same deterministic fit)."""
    all_rows, own_obs = [], []
    for (lay, _, t), (d, (rows, points, models)) in results:
        all_rows += [{"layout": lay, "trial": t, **r} for r in rows]
        if lay != layouts.OWN:
            continue
        own_obs.append(ca.random_part_table(d))
        n_arms = len(protocol.METHODS) * len(trial.default_arms(d))
        if first is None and sum(r["status"] == "ok" for r in rows) == n_arms:
            if models is None:
                rows, points, models = trial.evaluate(d, plan.cameras)
            first = (t, d, points, models)
    return all_rows, own_obs, first


def _layout_lines(rows_all: pd.DataFrame) -> list[str]:
    """Verdict lines: each comparison layout's paired RMS difference from the rig's own."""
    ls = layouts.summary(rows_all)
    return [f"layout {r['layout']} − rig's own, {r['arm']}, RMS {r['axis']}: "
            f"{r['diff_vs_rig_mm']:+.3f} mm (sd {r['diff_sd_mm']:.3f} mm, standard error "
            f"{r['diff_sd_mm'] / np.sqrt(r['n_paired']):.3f} mm)"
            for _, r in ls[ls["layout"] != layouts.OWN].iterrows()]


def _manifest(data, trials, seed, spp, rig_path, plan, shown, d0, rows_all, seconds, extra,
              verdict) -> dict:
    return {"command": "reproduce", "data": data, "trials": int(trials), "seed": int(seed),
            "spp": spp, "rig": None if rig_path is None else str(rig_path),
            "sigma_px": protocol.SIGMA_PX if data == "analytic" else None,
            "n_translations": protocol.N_TRANSLATIONS, "shown_trial": shown,
            "arms": [trial.arm_label(m, c) for m, c in trial.arms(
                corrected=trial.default_arms(d0))],
            "layouts": plan.described, "variance": VARIANCE[data],
            "render_seed_per_trial": data == "rendered",
            "failed_calibrations": int((rows_all["status"] != "ok").sum()),
            "seconds": round(seconds, 2), **extra,
            "versions": _versions(), "verdict": verdict}


def run(reports_dir="reports", **kw) -> dict:
    """:func:`write_reports`, then the earlier run's reports it did not write again are
    removed (``result["removed"]``), so the folder holds one run's reports, never two."""
    out = Path(reports_dir)
    earlier = reproduce_files.earlier_reports(out)
    result = write_reports(reports_dir, **kw)
    result["removed"] = sorted(earlier - {Path(f).name for f in result["files"]})
    for name in result["removed"]:
        (out / name).unlink(missing_ok=True)
    return result


@writes_one_set("reports_dir", inputs={"rig_path": "--rig file",   # all the reports of
                                       "compare_layout": "--compare-layout file"},  # one run
                owns=reproduce_files.owns)
def write_reports(reports_dir="reports", data: str = "auto", trials: int = DEFAULT_TRIALS,
                  spp: int | None = DEFAULT_SPP, seed: int = DEFAULT_SEED, rig_path=None,
                  progress: bool = True, workers: int | None = None,
                  compare_layout: str | None = "zigzag", compare_trials: int | None = None,
                  accuracy_trials: int = 100) -> dict:
    """Run the reproduction and write the reports (as one set: :mod:`calib.outputs`).

    Parameters
    ----------
    reports_dir : path-like
        Output folder: ``table1.{md,csv,tex}``, ``table2.{md,csv,tex}``,
        ``error_map.png``, ``line_profiles.png`` (rendered only), ``trials.csv``,
        ``reproduce.json``; rendered: ``layouts.md`` and ``corrected_accuracy.md``.
    data : {"auto", "rendered", "analytic"}
        ``auto`` renders when the renderer is available, else analytic.
    trials : int
        Repeated trials (seeds derived from ``seed`` and the trial index).
    spp : int or None
        Samples per pixel of rendered lines (None: the rig's default).
    seed : int
    rig_path : path-like, optional
        A rig TOML overriding the default rig (rendered data only).
    workers : int, optional
        Processes for rendered trials (default
        :func:`experiments.trial_pool.default_workers`: one per core); 1 runs them here.
        The results do not depend on it (:mod:`experiments.trial_pool`).
    compare_layout : str or None
        Rendered only: also run the trials with the target at this layout
        (:func:`experiments.layouts.overrides`: ``"zigzag"`` or a TOML with a
        ``[target] placement``) and write ``layouts.md``; None, or a layout equal to
        the rig's own, runs the rig's own only.
    compare_trials : int, optional
        Trials of the comparison layout (default ``trials``; trial indices 0..n−1, so
        paired with the rig's own).
    accuracy_trials : int
        Analytic trials of the corrected-accuracy reference (rendered only; 0 skips it).

    Returns
    -------
    dict
        ``data``, ``trials``, ``seconds``, ``files`` and the verdict lines. What needs
        only the rig's own trials (tables, figures, checks) is done while the workers go on.
    """
    _check_counts(trials, seed, spp, compare_trials)
    data = _resolve_data(data)
    t0 = time.perf_counter()
    if data == "analytic" and rig_path is not None:
        raise InputError("--rig applies to rendered data only")
    if data == "analytic" and compare_layout not in (None, "zigzag"):
        raise InputError(f"--compare-layout {compare_layout}: applies to rendered data only "
                         "(analytic trials use the rig's own layout)")
    if compare_layout is not None:
        layouts.overrides(compare_layout)          # a bad LAYOUT is refused before any output
    if data == "rendered" and int(trials) < 2 and (compare_layout is not None
                                                   or int(accuracy_trials) > 0):
        raise InputError(f"--trials {trials}: rendered data need --trials >= 2 (the random "
                         "part of the detected centres, which corrected_accuracy.md and "
                         "layouts.md use, is their spread over trials)")
    out = Path(reports_dir)
    out.mkdir(parents=True, exist_ok=True)
    if workers is not None and int(workers) < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    plan = layouts.plan_trials(data, rig_path, trials, compare_layout, compare_trials)
    results = zip(plan.jobs, tqdm(_results(plan, data, rig_path, spp, seed, workers),
                                  total=len(plan.jobs), desc=f"reproduce ({data})",
                                  unit="trial", disable=not progress))
    own_rows, own_obs, first = _collect(itertools.islice(results, plan.n_own), plan)
    rows = pd.DataFrame(own_rows)
    if first is None:
        raise InputError("calibration failed in every trial: "
                         + "; ".join(sorted(set(rows.loc[rows["status"] != "ok", "detail"]))))
    shown, d0, points, models = first
    files = _write(out, data, shown, d0, points, models, rows, plan.cameras, trials, seed, spp)
    verdict = tables.verdict(tables.trials_summary(rows[rows["status"] == "ok"]))
    accuracy = None
    if data == "rendered" and accuracy_trials and int(accuracy_trials) > 0:
        accuracy = ca.check(rows, plan.cameras, plan.rig.target.positions(),
                            ca.random_part_px(own_obs), seed, int(accuracy_trials),
                            rig=plan.rig)
    predicted = _predictions(plan, rig_path, own_obs) if plan.compares else None
    rest, _, _ = _collect(results, plan, first)
    rows_all = pd.DataFrame(own_rows + rest)
    write_atomic(out / "trials.csv", rows_all.to_csv(index=False, float_format="%.17g"))
    if plan.compares:
        files.append(_write_layouts(out, rows_all, plan, data, trials, *predicted))
        verdict += _layout_lines(rows_all)
    extra = {}
    if accuracy is not None:
        files.append(ca.write(accuracy, out, VARIANCE[data]))
        verdict += ca.lines(accuracy)
        extra["corrected_accuracy"] = accuracy
    seconds = time.perf_counter() - t0
    files.append(out / "reproduce.json")
    extra["files"] = [Path(f).name for f in files]
    manifest = _manifest(data, trials, seed, spp, rig_path, plan, shown, d0, rows_all,
                         seconds, extra, verdict)
    write_atomic(out / "reproduce.json", json.dumps(manifest, indent=2) + "\n")
    return {"data": data, "trials": int(trials), "seconds": seconds, "files": files,
            "verdict": verdict}


def _predictions(plan: layouts.TrialPlan, rig_path, own_obs):
    """The planner's predicted RMS per layout at the measured random σ, and that σ."""
    sig = ca.random_part_px(own_obs)["sigma_px"]
    pos = {layouts.OWN: plan.rig.target.positions(), **plan.positions}
    return layouts.predictions(rig_path, pos, sig), sig


def _write_layouts(out, rows_all, plan: layouts.TrialPlan, data, trials, predicted, sig):
    """``layouts.md``: the layouts side by side (:func:`experiments.layouts.write`)."""
    n_c = len(plan.jobs) - plan.n_own
    note = ("" if n_c == int(trials) else f"The comparison layout ran {n_c} trials, "
            f"the rig's own {int(trials)}; the paired differences use the common ones.")
    return layouts.write(rows_all, out, plan.described, VARIANCE[data], note, predicted, sig)


def _write(out, data, shown, d0, points, models, rows, cameras, trials, seed, spp):
    """Tables 1 and 2 and the figures of the shown trial (matplotlib imported only here)."""
    from . import figures

    bad = rows.loc[rows["status"] != "ok", "status"]
    n_fail = len(bad)
    fails = (f" {n_fail} of {len(rows)} calibrations failed over the {trials} trials "
             f"({', '.join(sorted(set(bad)))}); "
             f"the tables show trial {shown}, the first in which every arm calibrated."
             if n_fail else f" Trial {shown} shown.")
    if data == "analytic":
        how = (f"Analytic observations: exact projection through Table 1's rig plus i.i.d. "
               f"Gaussian pixel noise σ = {protocol.SIGMA_PX} px; seed {seed}; no detection "
               f"bias, hence no corrected arm.{fails}")
    else:
        how = (f"Rendered observations (Mitsuba, detected rod centres; detection RMS vs truth "
               f"{d0.detection_rms_px:.3f} px); spp {spp or 'rig default'}, seed {seed}. "
               "Arms: each method without and with the detection-bias correction (told the "
               f"rig's own lasers and rod diameter).{fails}")
    var = f"Error bars: {VARIANCE[data]}"
    cap1 = (how + " Estimates ± 1σ from the model covariance; `true` is the rig (Table 1 "
            "as published); sd(trials) is the spread over " f"{trials} trials. " + var)
    cap2 = (how + " `paper` columns are the published Table 2 errors. wang2022 = Wang et al. "
            "2022 (n = 7 translations of the 8-rod target); ma2014 = Ma et al. 2014 baseline "
            "(one rod at its 15 special locations).")
    files = tables.write_table1(tables.table1_long(cameras, models, _spread(rows)), out, cap1)
    ok = rows[rows["status"] == "ok"]
    files += tables.write_table2(points, ok, out, cap2, variance=var)
    files.append(figures.error_map(models, cameras, points, out / "error_map.png",
                                   title=f"Table 2 points, {data} data, trial {shown}"))
    if "profiles" in d0.aux:
        files.append(figures.line_profiles(d0.aux["profiles"], out / "line_profiles.png",
                                           title=f"rendered line profiles, trial {shown}"))
    files.append(out / "trials.csv")
    return files


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for pkg in ("linescan-testbench", "numpy", "scipy", "mitsuba", "drjit"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


def summary_lines(result: dict) -> list[str]:
    """Lines the CLI prints after a run."""
    lines = [f"reproduce ({result['data']}, {result['trials']} trials) "
             f"in {result['seconds']:.1f} s"]
    lines += [f"  {s}" for s in result["verdict"]]
    lines += [f"  wrote {p}" for p in result["files"]]
    lines += [f"  removed {name} (of the earlier run; not written by this one)"
              for name in result.get("removed", ())]
    return lines


__all__ = ["run", "summary_lines", "rendered_available", "missing_renderer", "DEFAULT_SEED",
           "DEFAULT_TRIALS"]
