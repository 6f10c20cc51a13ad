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
number of workers. ``OUT/sweep.json`` records the resolved settings; a restart
with different settings in the same folder is refused.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from calib.errors import InputError, LinescanError

from . import config as cfgmod
from . import protocol, seeds, trial

#: Trials per chunk (one Parquet part each).
CHUNK_TRIALS = 2
#: Tiny (dry-run) mode: samples per pixel and rig overrides that make renders cheap.
TINY_SPP = 16
TINY_RIG = {"sensor.rows": 8}
#: Identity columns, in order, at the front of every results row.
KEY_COLUMNS = ("config", "sweep", "point", "x", "trial", "data", "method")
SEED_COLUMNS = ("seed", "seed_calib", "seed_test", "seed_render", "seed_sensor")


def _rig_for(point: cfgmod.SweepPoint, need_render: bool):
    """The rig of a point (rendered), or its cameras alone (analytic)."""
    try:
        from sim.rig import load_rig
    except ImportError:
        if need_render:
            raise
        if any(k.startswith("cameras") for k in point.overrides):
            raise InputError("camera overrides need sim.rig") from None
        return None, protocol.DEFAULT_CAMERAS
    rig = load_rig(overrides=point.overrides)
    return rig, rig.cameras


def run_chunk(spec: dict, point: cfgmod.SweepPoint, trials) -> pd.DataFrame:
    """All rows of some trials of one config point (runs on a worker).

    Parameters
    ----------
    spec : dict
        ``config``, ``seed``, ``data`` ("rendered" = rendered + analytic arms,
        or "analytic"), ``spp``, ``columns`` (the results schema).
    point : SweepPoint
    trials : sequence of int

    Returns
    -------
    pandas.DataFrame
        Rows in the order of ``spec["columns"]``, sorted by the key columns.
    """
    seed = spec["seed"]
    rig, cameras = _rig_for(point, spec["data"] == "rendered" and not point.analytic_only)
    rows = []
    for t in trials:
        ident = {"config": spec["config"], "sweep": point.sweep, "point": point.index,
                 "x": point.x, point.param: point.x, "trial": int(t), "seed": seed,
                 "seed_test": seeds.int_seed(seed, point.index, t, "test")}
        sigma = point.analytic_sigma_px
        if spec["data"] == "rendered" and not point.analytic_only:
            from . import rendered

            try:
                d = rendered.rendered_data(rig, spp=spec["spp"], seed=seed, point=point.index,
                                           trial=t, threads=rendered.worker_threads())
            except LinescanError as exc:         # recorded per row, like a failed calibration
                rr = [{"method": m, "data": "rendered", "status": type(exc).__name__,
                       "detail": str(exc)} for m in protocol.METHODS]
            else:
                if np.isfinite(d.detection_rms_px):  # else nothing detected: keep the config's
                    sigma = d.detection_rms_px
                rr, _, _ = trial.evaluate(d, cameras)
            rows += [{**ident, **r, "seed_render": rendered.render_seed_for(seed, point.index, t),
                      "seed_sensor": seeds.int_seed(seed, point.index, t, "sensor")} for r in rr]
        d = trial.analytic_data(cameras, sigma, seed, point.index, t,
                                n_translations=point.n_translations)
        ra, _, _ = trial.evaluate(d, cameras)
        rows += [{**ident, **r} for r in ra]
    for r in rows:
        r["seed_calib"] = seeds.int_seed(seed, point.index, r["trial"], f"calib_{r['method']}")
    return _conform(pd.DataFrame(rows), spec["columns"])


def _columns(cfg: cfgmod.SweepConfig) -> list[str]:
    from calib.model import PARAM_NAMES

    params = list(dict.fromkeys(sw["param"] for sw in cfg.sweeps))
    metric = ["status", "detail", "sigma_px", "detection_rms_px", "rms_px_cam1", "rms_px_cam2",
              "rms_x_mm", "rms_y_mm", "max_abs_dx_mm", "max_abs_dy_mm", "n_failed",
              "pred_sigma_x_mm", "pred_sigma_y_mm", "n_missing_calib", "n_missing_test"]
    errs = [f"err_cam{k}_{'theta_deg' if n == 'theta_rad' else n}" for k in (1, 2)
            for n in PARAM_NAMES]
    return [*KEY_COLUMNS, *params, *SEED_COLUMNS, *metric, *errs]


def _conform(df: pd.DataFrame, columns: list[str]) -> pd.DataFrame:
    """Fixed columns and dtypes, so that every part has one schema."""
    df = df.reindex(columns=columns)
    for c in columns:
        if c in ("config", "sweep", "data", "method", "status", "detail"):
            df[c] = df[c].astype(object).fillna("").astype(str)
        elif c in ("point", "trial") or c in SEED_COLUMNS:
            df[c] = df[c].fillna(-1).astype("int64")
        else:
            df[c] = df[c].astype("float64")
    return df.sort_values(list(KEY_COLUMNS[2:])).reset_index(drop=True)


def _part_name(point: int, trials) -> str:
    return f"part-p{point:04d}-t{min(trials):05d}-{max(trials):05d}.parquet"


def _done(parts_dir: Path) -> set:
    """(point, trial) pairs already written, read from the part names."""
    done = set()
    for f in parts_dir.glob("part-p*-t*-*.parquet"):
        p, a, b = f.stem.split("-")[1:]
        done |= {(int(p[1:]), t) for t in range(int(a[1:]), int(b) + 1)}
    return done


def _write_part(parts_dir: Path, df: pd.DataFrame, point: int, trials) -> Path:
    final = parts_dir / _part_name(point, trials)
    tmp = parts_dir / f".tmp-{uuid.uuid4().hex}.parquet"    # ignored by readers ('.' prefix)
    df.to_parquet(tmp, index=False)
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, final)
    return final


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


def _manifest(out: Path, identity: dict) -> None:
    path = out / "sweep.json"
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("identity") != identity:
            diff = sorted(k for k in set(old.get("identity", {})) | set(identity)
                          if old.get("identity", {}).get(k) != identity.get(k))
            raise InputError(f"{out} holds a sweep with different settings ({', '.join(diff)}); "
                             "use another --out or the same arguments")
        return
    tmp = out / ".sweep.json.tmp"
    tmp.write_text(json.dumps({"identity": identity, "created": time.strftime("%FT%T")},
                              indent=2) + "\n")
    os.replace(tmp, path)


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
        Trials per point (default: the config's; tiny: 1). Raising it later in
        the same folder adds trials; finished ones are kept.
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
    n_trials = 1 if tiny else int(trials or cfg.trials)
    if n_trials < 1:
        raise InputError(f"--trials must be >= 1, got {n_trials}")
    spp = spp or (TINY_SPP if tiny else cfg.spp)
    if tiny:
        cfg = cfgmod.SweepConfig(**{**cfg.__dict__, "tiny": {
            "rig": {**TINY_RIG, **cfg.tiny.get("rig", {})}}})
    points = cfg.points(tiny=tiny)
    out = Path(out_dir)
    parts = out / "results.parquet"
    parts.mkdir(parents=True, exist_ok=True)
    identity = {**cfg.identity(), "data": data, "spp": spp, "tiny": bool(tiny)}
    _manifest(out, identity)
    done = _done(parts)
    todo = _chunks(points, n_trials, done, max(1, int(chunk_trials)))
    spec = {"config": cfg.name, "seed": cfg.seed, "data": data, "spp": spp,
            "columns": _columns(cfg)}
    total = len(points) * n_trials
    bar = tqdm(total=total, initial=total - sum(len(t) for _, t in todo), unit="trial",
               desc=f"sweep {cfg.name} ({data})", disable=not progress)
    written = 0
    try:
        for pt, tr, df in _execute(spec, todo, workers, scheduler):
            _write_part(parts, df, pt.index, tr)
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


def _execute(spec, todo, workers, scheduler):
    """Yield ``(point, trials, rows)`` as chunks finish (any order)."""
    if not todo:
        return
    if scheduler is None and workers == 0:
        for pt, tr in todo:
            yield pt, tr, run_chunk(spec, pt, tr)
        return
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=40)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futs = {client.submit(run_chunk, spec, pt, tr, pure=False): (pt, tr) for pt, tr in todo}
        for fut in as_completed(futs):
            pt, tr = futs[fut]
            yield pt, tr, fut.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def load_results(out_dir) -> pd.DataFrame:
    """All finished rows of a sweep, in a canonical order (independent of how it ran)."""
    parts = Path(out_dir) / "results.parquet"
    if not parts.is_dir() or not any(parts.glob("part-*.parquet")):
        raise InputError(f"{out_dir}: no results (results.parquet/part-*.parquet)")
    df = pd.concat([pd.read_parquet(f) for f in sorted(parts.glob("part-*.parquet"))],
                   ignore_index=True)
    return df.sort_values(list(KEY_COLUMNS[2:])).reset_index(drop=True)


def summary_line(result: dict) -> str:
    return (f"sweep {result['config']} ({result['data']}): {result['n_points']} points x "
            f"{result['n_trials']} trials, {result['chunks_run']} chunks run, "
            f"{result['rows']} rows in {result['out']}/results.parquet "
            f"({result['seconds']:.1f} s)")

