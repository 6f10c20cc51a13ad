"""``linescan reproduce``: the paper's Tables 1 and 2 on our rig, with both methods.

SYNOPSIS::

    from experiments import reproduce
    summary = reproduce.run("reports", data="analytic", trials=20, seed=20220621)

Protocol (every default from the paper; see :mod:`experiments.protocol`):
Table 1's rig, n = 7 translations of the 8-rod target for ``wang2022``, one rod
at each of the 15 special locations for ``ma2014``, and Table 2's 21 test
points. ``data="analytic"`` observes by exact projection plus i.i.d. Gaussian
pixel noise σ = 0.43 px; ``data="rendered"`` renders, detects and measures line
images (:mod:`experiments.rendered`). The first trial in which both methods
calibrate fills the tables and figures (failures are counted and reported);
all trials give the spread of Table 2's RMS per method and axis.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from calib.fileio import write_atomic

from . import figures, protocol, tables, trial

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
    """sd over trials of each parameter estimate (estimate − truth has the same sd)."""
    out = []
    ok = rows[rows["status"] == "ok"]
    for method, g in ok.groupby("method"):
        for c in g.columns:
            if c.startswith("err_cam") and g[c].notna().sum() > 1:
                cam, name = int(c[7]), c[9:]
                out.append({"method": method, "camera": cam, "parameter": name,
                            "sd_over_trials": float(g[c].std(ddof=1))})
        for k in (1, 2):
            if len(g) > 1:
                out.append({"method": method, "camera": k, "parameter": "rms_px",
                            "sd_over_trials": float(g[f"rms_px_cam{k}"].std(ddof=1))})
    return pd.DataFrame(out, columns=["method", "camera", "parameter", "sd_over_trials"])


def rendered_trial(rig_path, spp, seed: int, t: int, threads: int | None = None):
    """Trial ``t``'s rendered data (:func:`experiments.rendered.rendered_data`, render seed
    per trial, profiles kept): what each worker of :func:`run` computes."""
    from . import rendered

    return rendered.rendered_data(rendered.load_rig(rig_path), spp=spp, seed=seed, point=0, trial=t,
                                  keep_profiles=True, vary_render_seed=True, threads=threads)


def _init_worker(threads: int) -> None:
    # once per worker process: its share of the cores for Dr.Jit
    from . import rendered
    rendered.set_render_threads(threads)


def _rendered_trials(rig_path, spp, seed, trials: int, workers: int):
    """Rendered trial data in trial order: in this process (``workers == 1``, Dr.Jit on
    every core) or in ``workers`` processes with one Dr.Jit thread each (all the
    rendering-side Python — noise, detection — then runs in parallel too)."""
    if workers <= 1:
        for t in range(trials):
            yield rendered_trial(rig_path, spp, seed, t)
        return
    import multiprocessing
    import sys
    from concurrent.futures import ProcessPoolExecutor

    # fork (workers inherit the imports: seconds saved per worker) only while this process
    # has not started Dr.Jit, whose thread pool does not survive a fork; else spawn
    fork_ok = "drjit" not in sys.modules and "fork" in multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if fork_ok else "spawn")
    if fork_ok:                # what every worker needs, imported once here (no Dr.Jit yet)
        import calib.rod_matching  # noqa: F401
        import calib.stereo  # noqa: F401
        import sim.render  # noqa: F401
        import sim.truth  # noqa: F401
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(1,)) as ex:
        futures = [ex.submit(rendered_trial, rig_path, spp, seed, t) for t in range(trials)]
        for fut in futures:
            yield fut.result()


def default_workers(trials: int) -> int:
    """Worker processes for rendered trials: one per core, at most one per trial."""
    import os

    return max(1, min(int(trials), os.cpu_count() or 1))


def run(reports_dir="reports", data: str = "auto", trials: int = DEFAULT_TRIALS,
        spp: int | None = DEFAULT_SPP, seed: int = DEFAULT_SEED, rig_path=None,
        progress: bool = True, workers: int | None = None) -> dict:
    """Run the reproduction and write the reports.

    Parameters
    ----------
    reports_dir : path-like
        Output folder: ``table1.{md,csv,tex}``, ``table2.{md,csv,tex}``,
        ``error_map.png``, ``line_profiles.png`` (rendered only),
        ``trials.csv`` and ``reproduce.json``.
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
        Processes for rendered trials (default :func:`default_workers`: one per core);
        1 runs them here. The results do not depend on it: each trial's data depends on
        its seeds only, and renders are bitwise the same for any Dr.Jit thread count.

    Returns
    -------
    dict
        ``data``, ``trials``, ``seconds``, ``files`` and the verdict lines.
    """
    from calib.errors import InputError

    if int(trials) < 1:
        raise InputError(f"--trials must be >= 1, got {trials}")
    if int(seed) < 0:
        raise InputError(f"--seed must be >= 0, got {seed}")
    if spp is not None and int(spp) < 1:
        raise InputError(f"--spp must be >= 1, got {spp}")
    if data == "auto":
        missing = missing_renderer()
        data = "rendered" if missing is None else "analytic"
        if missing is not None:
            print(f"linescan reproduce: the renderer is not installed (no module "
                  f"{missing!r}); using analytic observations", flush=True)
    if data not in ("rendered", "analytic"):
        raise InputError(f"--data must be rendered or analytic, got {data!r}")
    t0 = time.perf_counter()
    if data == "analytic" and rig_path is not None:
        raise InputError("--rig applies to rendered data only")
    out = Path(reports_dir)
    out.mkdir(parents=True, exist_ok=True)
    if workers is not None and int(workers) < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if data == "rendered":
        from . import rendered

        cameras = rendered.load_rig(rig_path).cameras      # checks the rig file up front
        n_workers = default_workers(trials) if workers is None else int(workers)
        datas = _rendered_trials(rig_path, spp, seed, int(trials), n_workers)
    else:
        cameras = protocol.DEFAULT_CAMERAS
        datas = (trial.analytic_data(cameras, protocol.SIGMA_PX, seed, 0, t)
                 for t in range(int(trials)))

    all_rows, first = [], None
    for t, d in enumerate(tqdm(datas, total=int(trials), desc=f"reproduce ({data})",
                               unit="trial", disable=not progress)):
        rows, points, models = trial.evaluate(d, cameras)
        all_rows += [{"trial": t, **r} for r in rows]
        if first is None and len(models) == len(protocol.METHODS) * len(trial.default_arms(d)):
            first = (t, d, points, models)
    rows = pd.DataFrame(all_rows)
    if first is None:
        raise InputError("calibration failed in every trial: "
                         + "; ".join(sorted(set(rows.loc[rows["status"] != "ok", "detail"]))))
    shown, d0, points, models = first
    # tables and figures of the uncorrected arms (the corrected arms' reports come next)
    models = {m: mod for (m, c), mod in models.items() if not c}
    points = points[~points["corrected"].astype(bool)].drop(columns="corrected")
    rows = rows[~rows["corrected"].astype(bool)]
    files = _write(out, data, shown, d0, points, models, rows, cameras, trials, seed, spp)
    seconds = time.perf_counter() - t0
    summary = tables.trials_summary(rows[rows["status"] == "ok"])
    verdict = tables.verdict(summary)
    manifest = {"command": "reproduce", "data": data, "trials": int(trials), "seed": int(seed),
                "spp": spp, "rig": None if rig_path is None else str(rig_path),
                "sigma_px": protocol.SIGMA_PX if data == "analytic" else None,
                "n_translations": protocol.N_TRANSLATIONS, "shown_trial": first[0],
                "failed_calibrations": int((rows["status"] != "ok").sum()),
                "seconds": round(seconds, 2),
                "versions": _versions(), "verdict": verdict}
    write_atomic(out / "reproduce.json", json.dumps(manifest, indent=2) + "\n")
    files.append(out / "reproduce.json")
    return {"data": data, "trials": int(trials), "seconds": seconds, "files": files,
            "verdict": verdict}


def _write(out, data, shown, d0, points, models, rows, cameras, trials, seed, spp):
    bad = rows.loc[rows["status"] != "ok", "status"]
    n_fail = len(bad)
    fails = (f" {n_fail} of {len(rows)} calibrations failed over the {trials} trials "
             f"({', '.join(sorted(set(bad)))}); "
             f"the tables show trial {shown}, the first in which both methods calibrated."
             if n_fail else f" Trial {shown} shown.")
    if data == "analytic":
        how = (f"Analytic observations: exact projection through Table 1's rig plus i.i.d. "
               f"Gaussian pixel noise σ = {protocol.SIGMA_PX} px; seed {seed}.{fails}")
    else:
        how = (f"Rendered observations (Mitsuba, detected rod centres; detection RMS vs truth "
               f"{d0.detection_rms_px:.3f} px); spp {spp or 'rig default'}, seed {seed}.{fails}")
    cap1 = (how + " Estimates ± 1σ from the model covariance; `true` is the rig (Table 1 "
            "as published); sd(trials) is the spread over " f"{trials} trials.")
    cap2 = (how + " `paper` columns are the published Table 2 errors. wang2022 = Wang et al. "
            "2022 (n = 7 translations of the 8-rod target); ma2014 = Ma et al. 2014 baseline "
            "(one rod at its 15 special locations).")
    files = tables.write_table1(tables.table1_long(cameras, models, _spread(rows)), out, cap1)
    ok = rows[rows["status"] == "ok"]
    files += tables.write_table2(points, ok, out, cap2)
    files.append(figures.error_map(models, cameras, points, out / "error_map.png",
                                   title=f"Table 2 points, {data} data, trial {shown}"))
    if "profiles" in d0.aux:
        files.append(figures.line_profiles(d0.aux["profiles"], out / "line_profiles.png",
                                           title=f"rendered line profiles, trial {shown}"))
    write_atomic(out / "trials.csv", rows.to_csv(index=False, float_format="%.17g"))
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
    return lines


__all__ = ["run", "summary_lines", "rendered_available", "missing_renderer", "DEFAULT_SEED",
           "DEFAULT_TRIALS"]
