"""``linescan sweep``: run a config's trials on dask.distributed, resumably and deterministically.

SYNOPSIS::

    from experiments import sweep
    result = sweep.run_sweep("experiments/noise.toml", "out/noise", trials=8)
    df = sweep.load_results("out/noise")

Each trial runs the whole chain for both methods — render, detect, calibrate,
measure Table 2's 21 points — and the same trial on analytic observations
(exact projection plus Gaussian noise at the rendered trial's detection σ). One
row per (point, trial, data, method). Work is cut into chunks (one config
point, a few trials); each finished chunk is one Parquet part under
``OUT/results.parquet/``, written atomically (temporary name, then rename), so
a sweep killed at any moment and started again with the same arguments loses
no finished trial and repeats none. Seeds come from (config seed, point,
trial) alone (:mod:`experiments.seeds`), so results do not depend on the
number of workers. ``OUT/sweep.json`` records the resolved settings and the trials
per point; a restart with different settings or fewer trials in the same folder is
refused, and a running sweep holds ``OUT/.linescan.lock`` (:mod:`calib.dirlock`).
Part names carry a checksum of their bytes: a corrupt part is set aside and run again.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from calib.dirlock import folder_lock
from calib.errors import InputError, LinescanError

from . import config as cfgmod
from . import protocol, seeds, trial
from .sweepdir import (  # noqa: F401  (re-exported: the sweep's public API)
    KEY_COLUMNS,
    CorruptPartWarning,
    ForeignPartWarning,
    check_manifest,
    done_trials,
    load_results,
    read_manifest,
    write_part,
)

#: Trials per chunk (one Parquet part each).
CHUNK_TRIALS = 2
#: Tiny (dry-run) mode: samples per pixel and rig overrides that make renders cheap.
TINY_SPP = 16
TINY_RIG = {"sensor.rows": 8}
SEED_COLUMNS = ("seed", "seed_calib", "seed_test", "seed_render", "seed_sensor")


def _rig_for(point: cfgmod.SweepPoint):
    """The rig of a point and its cameras (:func:`calib.rig.load_rig`)."""
    from calib.rig import load_rig
    rig = load_rig(overrides=point.overrides)
    return rig, rig.cameras


#: Arms of a rendered point, in report order: uncorrected, corrected told the rig's own
#: illumination, corrected told the point's ``[sweep.supplied]`` one (results ``illumination``).
ARMS = (("none", False), ("exact", True), ("supplied", True))


def supplied_illumination(exact, point: cfgmod.SweepPoint):
    """What the correction is told in a rendered point's ``supplied`` arm: ``exact`` (a
    :class:`calib.lasers.Illumination`: the trial's, what its user measured) changed by
    the point's ``[sweep.supplied]`` (:func:`experiments.config.apply_supplied`); None
    without one. Raises InputError on a bad override."""
    return cfgmod.apply_supplied(exact, point.supplied) if point.supplied else None


def rendered_rows(d, cameras, point: cfgmod.SweepPoint) -> list[dict]:
    """Rows of one rendered trial: each method uncorrected (``illumination="none"``),
    corrected told the trial's own illumination (``"exact"``: the lasers, rod diameter and
    PSF as the user knows them, :func:`experiments.rendered.rendered_data`'s default, the
    same as ``calibrate --correct-bias --rig RENDER_DIR`` reads; the rig's own without
    ``[tolerances]``) and, with ``[sweep.supplied]``, told that changed (``"supplied"``)."""
    from dataclasses import replace

    rr, _, _ = trial.evaluate(d, cameras, corrected=(False, True))
    rows = [{**r, "illumination": "exact" if r["corrected"] else "none"} for r in rr]
    try:
        supplied = supplied_illumination(d.illumination, point)
    except LinescanError as exc:     # this trial's measured rig makes the override impossible
        return rows + [{"method": m, "data": d.data, "status": type(exc).__name__,
                        "corrected": True, "illumination": "supplied", "detail": str(exc)}
                       for m in protocol.METHODS]
    if supplied is not None:
        rs, _, _ = trial.evaluate(replace(d, illumination=supplied), cameras, corrected=(True,))
        rows += [{**r, "illumination": "supplied"} for r in rs]
    return rows


def run_chunk(spec: dict, point: cfgmod.SweepPoint, trials) -> pd.DataFrame:
    """All rows of some trials of one config point (runs on a worker).

    Parameters
    ----------
    spec : dict
        ``config``, ``seed``, ``data`` ("rendered" = rendered + analytic arms,
        or "analytic"), ``spp``, ``vary_render_seed``, ``columns`` (the results schema).
    point : SweepPoint
    trials : sequence of int

    Returns
    -------
    pandas.DataFrame
        Rows in the order of ``spec["columns"]``, sorted by the key columns. Rendered
        rows: both methods × :data:`ARMS` (``supplied`` only with ``point.supplied``);
        analytic rows: both methods uncorrected (no detection bias to correct).
    """
    seed = spec["seed"]
    vary = bool(spec.get("vary_render_seed", True))
    render = spec["data"] == "rendered" and not point.analytic_only
    rig, cameras = _rig_for(point)
    rows = []
    for t in trials:
        ident = {"config": spec["config"], "sweep": point.sweep, "point": point.index,
                 "x": point.x, point.param: point.x, "trial": int(t), "seed": seed,
                 "seed_test": seeds.int_seed(seed, point.index, t, "test")}
        sigma = point.analytic_sigma_px
        if render:
            from . import rendered

            try:
                d = rendered.rendered_data(rig, spp=spec["spp"], seed=seed, point=point.index,
                                           trial=t, threads=rendered.worker_threads(),
                                           vary_render_seed=vary)
            except LinescanError as exc:         # recorded per row, like a failed calibration
                rr = [{"method": m, "data": "rendered", "status": type(exc).__name__,
                       "corrected": c, "illumination": a, "detail": str(exc)}
                      for a, c in ARMS if a != "supplied" or point.supplied
                      for m in protocol.METHODS]
            else:
                if np.isfinite(d.detection_rms_px):  # else nothing detected: keep the config's
                    sigma = d.detection_rms_px
                rr = rendered_rows(d, cameras, point)
            rows += [{**ident, **r,
                      "seed_render": rendered.render_seed_for(seed, point.index, t, vary),
                      "seed_sensor": seeds.int_seed(seed, point.index, t, "sensor")} for r in rr]
        d = trial.analytic_data(cameras, sigma, seed, point.index, t,
                                n_translations=point.n_translations, rig=rig)
        ra, _, _ = trial.evaluate(d, cameras, corrected=(False,))
        rows += [{**ident, **r, "illumination": "none"} for r in ra]
    for r in rows:
        data_of = protocol.DATA_METHOD.get(r["method"], r["method"])
        r["seed_calib"] = seeds.int_seed(seed, point.index, r["trial"], f"calib_{data_of}")
    return _conform(pd.DataFrame(rows), spec["columns"])


def result_columns(cfg: cfgmod.SweepConfig) -> list[str]:
    """The columns of a sweep's results table, in order."""
    from calib.model import FIELD_NAMES

    params = list(dict.fromkeys(sw["param"] for sw in cfg.sweeps))
    metric = ["corrected", "illumination", "bias_iterations", "status", "detail", "sigma_px",
              "detection_rms_px", "rms_px_cam1", "rms_px_cam2",
              "rms_x_mm", "rms_y_mm", "rms_x_map_mm", "rms_y_map_mm", "max_abs_dx_mm",
              "max_abs_dy_mm", "n_failed",
              "pred_sigma_x_mm", "pred_sigma_y_mm", "n_missing_calib", "n_missing_test"]
    errs = [f"err_cam{k}_{n}" for k in (1, 2) for n in FIELD_NAMES]
    return [*KEY_COLUMNS, *params, *SEED_COLUMNS, *metric, *errs]


def _conform(df: pd.DataFrame, columns: list[str]) -> pd.DataFrame:
    """Fixed columns and dtypes, so that every part has one schema."""
    df = df.reindex(columns=columns)
    for c in columns:
        if c in ("config", "sweep", "data", "method", "status", "detail", "illumination"):
            df[c] = df[c].astype(object).fillna("").astype(str)
        elif c == "corrected":
            df[c] = df[c].astype(object).fillna(False).astype(bool)
        elif c in ("point", "trial") or c in SEED_COLUMNS:
            df[c] = df[c].fillna(-1).astype("int64")
        else:
            df[c] = df[c].astype("float64")
    return df.sort_values([*KEY_COLUMNS[2:], "illumination"]).reset_index(drop=True)


def _chunks(points, n_trials: int, done: set, size: int):
    """Missing trials of each point as runs of consecutive trials, at most ``size`` long."""
    out = []
    for pt in points:
        run = []
        for t in range(n_trials):
            if (pt.index, t) in done:
                if run:
                    out.append((pt, run))
                run = []
                continue
            run.append(t)
            if len(run) == size:
                out.append((pt, run))
                run = []
        if run:
            out.append((pt, run))
    return out


def run_sweep(config_path, out_dir, trials: int | None = None, workers: int | None = None,
              scheduler: str | None = None, tiny: bool = False, data: str = "auto",
              spp: int | None = None, progress: bool = True, chunk_trials: int = CHUNK_TRIALS,
              stop_after_chunks: int | None = None) -> dict:
    """Run (or resume) a sweep.

    Parameters
    ----------
    config_path : path-like
        Sweep config TOML (:mod:`experiments.config`).
    out_dir : path-like
        Output folder: ``results.parquet/`` (dataset of parts) and ``sweep.json``.
    trials : int, optional
        Trials per point (default: the folder's ``sweep.json`` on a resume, else the
        config's; tiny: 1). Raising it later in the same folder adds trials; finished
        ones are kept; lowering it is refused.
    workers : int, optional
        Local dask workers (processes, one thread each; default one per core).
        0 runs in this process without dask.
    scheduler : str, optional
        Address of an existing dask scheduler (``tcp://host:port``).
    tiny : bool
        Dry run: 1 trial, :data:`TINY_SPP`, :data:`TINY_RIG`, first and last
        value of each sub-sweep.
    data : {"auto", "rendered", "analytic"}
        ``rendered`` runs the rendered and the analytic arm; ``analytic`` only
        the latter; ``auto`` = rendered when the renderer is available.
    spp : int, optional
        Samples per pixel (default: the config's, else the rig's).
    chunk_trials : int
        Trials per chunk (part file). Not part of the results' identity.
    stop_after_chunks : int, optional
        Stop after writing this many parts (simulates a kill; for tests).

    Returns
    -------
    dict
        ``out``, ``n_points``, ``n_trials``, ``chunks_run``, ``chunks_skipped``,
        ``rows``, ``seconds``.
    """
    from .reproduce import rendered_available

    t0 = time.perf_counter()
    cfg = cfgmod.load_config(config_path)
    if data == "auto":
        data = "rendered" if rendered_available() else "analytic"
    if data not in ("rendered", "analytic"):
        raise InputError(f"--data must be rendered or analytic, got {data!r}")
    for name, v, lo in (("--trials", trials, 1), ("--spp", spp, 1), ("--workers", workers, 0)):
        if v is not None and (isinstance(v, bool) or int(v) != v or v < lo):
            raise InputError(f"{name} must be an integer >= {lo}, got {v!r}")
    if scheduler is not None:
        check_scheduler_address(scheduler)
    n_trials = 1 if tiny else trials          # None: the folder's count, else the config's
    if spp is None:
        spp = TINY_SPP if tiny else cfg.spp
    if tiny:
        cfg = cfgmod.SweepConfig(**{**cfg.__dict__, "tiny": {
            "rig": {**TINY_RIG, **cfg.tiny.get("rig", {})}}})
    points = cfg.points(tiny=tiny)
    check_points(points, need_render=data == "rendered")   # before anything is written
    client = connect_scheduler(scheduler) if scheduler is not None else None  # before writing
    try:
        out = Path(out_dir)
        parts = out / "results.parquet"
        out.mkdir(parents=True, exist_ok=True)
        with folder_lock(out, what="sweep"):
            return _run_locked(cfg, out, parts, points, n_trials, data, spp, tiny, workers,
                               client, progress, chunk_trials, stop_after_chunks, t0)
    finally:
        if client is not None:
            client.close()


def _run_locked(cfg, out, parts, points, n_trials, data, spp, tiny, workers, client,
                progress, chunk_trials, stop_after_chunks, t0) -> dict:
    identity = {**cfg.identity(), "data": data, "spp": spp, "tiny": bool(tiny)}
    n_trials = check_manifest(out, identity, n_trials, cfg.trials)
    parts.mkdir(exist_ok=True)            # after the manifest check: a refusal writes nothing
    done = done_trials(parts, identity)
    todo = _chunks(points, n_trials, done, max(1, int(chunk_trials)))
    spec = {"config": cfg.name, "seed": cfg.seed, "data": data, "spp": spp,
            "vary_render_seed": cfg.vary_render_seed, "columns": result_columns(cfg)}
    total = len(points) * n_trials
    bar = tqdm(total=total, initial=total - sum(len(t) for _, t in todo), unit="trial",
               desc=f"sweep {cfg.name} ({data})", disable=not progress)
    written = 0
    try:
        for pt, tr, df in _execute(spec, todo, workers, client):
            write_part(parts, df, pt.index, tr, identity=identity)
            written += 1
            bar.update(len(tr))
            if stop_after_chunks is not None and written >= stop_after_chunks:
                break
    finally:
        bar.close()
    rows = len(load_results(out)) if any(parts.glob("part-*.parquet")) else 0
    return {"out": str(out), "config": cfg.name, "data": data, "n_points": len(points),
            "n_trials": n_trials, "chunks_run": written, "chunks_skipped": len(done),
            "rows": rows, "seconds": time.perf_counter() - t0}


_ADDRESS_RE = re.compile(r"^([a-z][a-z0-9+.-]*://)?[^\s:/]+(:\d+)$|^[a-z][a-z0-9+.-]*://\S+$")


def check_scheduler_address(address: str) -> None:
    """Raise InputError unless ``address`` looks like a dask scheduler (``tcp://host:port``)."""
    if not isinstance(address, str) or not _ADDRESS_RE.match(address):
        raise InputError(f"--scheduler {address!r}: not a scheduler address; expected "
                         "tcp://HOST:PORT")


def check_points(points, need_render: bool) -> None:
    """Build every point's rig now: a bad override fails before any trial runs.

    Raises
    ------
    InputError
        Naming the sub-sweep, the swept value and the rig's complaint.
    """
    for pt in points:
        try:
            rig, _ = _rig_for(pt)
            if (pt.supplied or (need_render and not pt.analytic_only)):
                from calib.lasers import illumination_from_rig
                # the lasers and [sweep.supplied] too (on the nominal rig)
                supplied_illumination(illumination_from_rig(rig), pt)
        except LinescanError as exc:
            raise InputError(f"sweep {pt.sweep!r} at {pt.param} = {pt.x:g} (point {pt.index}): "
                             f"{exc}") from None


def connect_scheduler(address: str, timeout_s: float = 10.0):
    """A dask ``Client`` of the scheduler at ``address`` (InputError naming --scheduler).

    A ``tcp://host:port`` whose port refuses the connection is refused at once, instead of
    after dask's ``timeout_s`` of retries (nothing listens there)."""
    from urllib.parse import urlsplit

    from dask.distributed import Client
    try:
        url = urlsplit(address)
        if url.scheme == "tcp" and url.hostname and url.port:
            import socket
            try:
                socket.create_connection((url.hostname, url.port), timeout=timeout_s).close()
            except ConnectionRefusedError as exc:
                raise InputError(f"--scheduler {address}: cannot connect: {exc.strerror} "
                                 "(no scheduler listens there)") from None
            except OSError:
                pass                     # unreachable, slow, ...: dask's retries decide
        return Client(address, timeout=timeout_s)
    except (OSError, ValueError, TimeoutError) as exc:
        raise InputError(f"--scheduler {address}: cannot connect within {timeout_s:g} s: "
                         f"{exc}") from None


def _execute(spec, todo, workers, client):
    """Yield ``(point, trials, rows)`` as chunks finish (any order); ``client``: a connected
    scheduler's (None: a local cluster of ``workers``, or this process for 0)."""
    if not todo:
        return
    if client is None and workers == 0:
        for pt, tr in todo:
            yield pt, tr, run_chunk(spec, pt, tr)
        return
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if client is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=40)
        client = Client(cluster)
    try:
        futs = {client.submit(run_chunk, spec, pt, tr, pure=False): (pt, tr) for pt, tr in todo}
        for fut in as_completed(futs):
            pt, tr = futs[fut]
            yield pt, tr, fut.result()
    finally:
        if cluster is not None:            # a connected scheduler's client: run_sweep's
            client.close()
            cluster.close()


def summary_line(result: dict) -> str:
    return (f"sweep {result['config']} ({result['data']}): {result['n_points']} points x "
            f"{result['n_trials']} trials, {result['chunks_run']} chunks run, "
            f"{result['rows']} rows in {result['out']}/results.parquet "
            f"({result['seconds']:.1f} s)")

