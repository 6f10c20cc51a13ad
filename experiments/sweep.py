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

import hashlib
import io
import json
import os
import re
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from calib.dirlock import folder_lock
from calib.errors import InputError, LinescanError
from calib.fileio import write_atomic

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
                                           trial=t)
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


#: ``part-p<point>-t<first>-<last>-<sha256 of the bytes, 16 hex>.parquet``; parts written
#: before checksums (no last field) are still read, their Parquet footer checked instead.
_PART_RE = re.compile(r"^part-p(\d+)-t(\d+)-(\d+)(?:-([0-9a-f]{16}))?\.parquet$")


class CorruptPartWarning(UserWarning):
    """A result part failed its checksum; it is set aside and its trials run again."""


def _part_name(point: int, trials, digest: str) -> str:
    return f"part-p{point:04d}-t{min(trials):05d}-{max(trials):05d}-{digest}.parquet"


def _part_ok(f: Path, digest: str | None) -> bool:
    """The part's bytes match the checksum in its name (or, without one, its footer reads)."""
    try:
        if digest is not None:
            return hashlib.sha256(f.read_bytes()).hexdigest()[:16] == digest
        import pyarrow.parquet as pq
        pq.read_metadata(f)
        return True
    except Exception:        # unreadable in any way = corrupt
        return False


def _parts(parts_dir: Path):
    """``(path, point, trials, intact)`` of every part file, in name order."""
    out = []
    for f in sorted(parts_dir.glob("part-*.parquet")):
        m = _PART_RE.match(f.name)
        if m is None:
            out.append((f, -1, range(0), False))
            continue
        p, a, b, digest = m.groups()
        out.append((f, int(p), range(int(a), int(b) + 1), _part_ok(f, digest)))
    return out


def _done(parts_dir: Path) -> set:
    """(point, trial) pairs already written by intact parts; corrupt parts are set aside."""
    done = set()
    for f, p, trials, ok in _parts(parts_dir):
        if not ok:
            aside = f.with_name(f".corrupt-{f.name}")          # hidden: readers skip it
            os.replace(f, aside)
            warnings.warn(f"{f}: corrupt result part (checksum mismatch or unreadable); "
                          f"moved to {aside.name}, its trials run again", CorruptPartWarning,
                          stacklevel=2)
            continue
        done |= {(p, t) for t in trials}
    return done


def _write_part(parts_dir: Path, df: pd.DataFrame, point: int, trials) -> Path:
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    data = buf.getvalue()
    final = parts_dir / _part_name(point, trials, hashlib.sha256(data).hexdigest()[:16])
    write_atomic(final, data)               # hidden temporary name until complete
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


def read_manifest(out_dir) -> dict:
    """``OUT/sweep.json``: ``identity`` (what fixes the results) and ``trials`` per point.

    Raises
    ------
    InputError
        No such file (not a sweep folder), or a corrupt one.
    """
    path = Path(out_dir) / "sweep.json"
    if not path.is_file():
        raise InputError(f"{out_dir}: not a sweep folder (no sweep.json)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: corrupt sweep manifest ({exc}); restore it or start the "
                         "sweep in a new folder") from None
    ident = doc.get("identity") if isinstance(doc, dict) else None
    if not isinstance(ident, dict) or not all(k in ident for k in _IDENTITY_KEYS) or not (
            isinstance(ident["sweeps"], list) and all(isinstance(s, dict) and "name" in s
                                                       and "param" in s for s in ident["sweeps"])):
        raise InputError(f"{path}: corrupt sweep manifest (no complete 'identity'); restore it "
                         "or start the sweep in a new folder")
    trials = doc.get("trials")
    if trials is not None and (not isinstance(trials, int) or trials < 1):
        raise InputError(f"{path}: corrupt sweep manifest ('trials' = {trials!r})")
    return doc


_IDENTITY_KEYS = ("name", "seed", "rig", "sweeps", "tiny", "data", "spp")


def _manifest(out: Path, identity: dict, n_trials: int | None, default_trials: int) -> int:
    """Create or check ``sweep.json``; return the trials per point of this run.

    ``n_trials`` None: the folder's count (a new folder: ``default_trials``). A run with
    other settings, or fewer trials than the folder holds, is refused; more trials are
    recorded, and only the missing trials run.
    """
    path = out / "sweep.json"
    if path.exists():
        old = read_manifest(out)
        if old["identity"] != identity:
            diff = sorted(k for k in set(old["identity"]) | set(identity)
                          if old["identity"].get(k) != identity.get(k))
            raise InputError(f"{out} holds a sweep with different settings ({', '.join(diff)}); "
                             "use another --out or the same arguments")
        have = old.get("trials")                 # None: written before trials were recorded
        if n_trials is None:
            n_trials = default_trials if have is None else have
        if have is not None and n_trials < have:
            raise InputError(f"{out} holds {have} trials per point; --trials {n_trials} would "
                             f"leave a different sweep (a resume may only add trials: "
                             f"--trials >= {have})")
        if have == n_trials:
            return n_trials
        doc = {**old, "trials": n_trials}
    else:
        n_trials = default_trials if n_trials is None else n_trials
        doc = {"identity": identity, "trials": n_trials, "created": time.strftime("%FT%T")}
    write_atomic(path, json.dumps(doc, indent=2) + "\n")
    return n_trials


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
    out = Path(out_dir)
    parts = out / "results.parquet"
    parts.mkdir(parents=True, exist_ok=True)
    with folder_lock(out, what="sweep"):
        return _run_locked(cfg, out, parts, points, n_trials, data, spp, tiny, workers,
                           scheduler, progress, chunk_trials, stop_after_chunks, t0)


def _run_locked(cfg, out, parts, points, n_trials, data, spp, tiny, workers, scheduler,
                progress, chunk_trials, stop_after_chunks, t0) -> dict:
    identity = {**cfg.identity(), "data": data, "spp": spp, "tiny": bool(tiny)}
    n_trials = _manifest(out, identity, n_trials, cfg.trials)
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
            _rig_for(pt, need_render and not pt.analytic_only)
        except LinescanError as exc:
            raise InputError(f"sweep {pt.sweep!r} at {pt.param} = {pt.x:g} (point {pt.index}): "
                             f"{exc}") from None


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
        try:
            client = Client(scheduler)
        except (OSError, ValueError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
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
    """All finished rows of a sweep, in a canonical order (independent of how it ran).

    Each (point, trial, data, method) appears once: identical copies of a row (two
    parts covering one trial) are kept once, never averaged twice.

    Raises
    ------
    InputError
        No parts; a corrupt part (run the sweep again to recompute it); two parts that
        disagree about one trial.
    """
    parts = Path(out_dir) / "results.parquet"
    found = _parts(parts) if parts.is_dir() else []
    if not found:
        raise InputError(f"{out_dir}: no results (results.parquet/part-*.parquet)")
    bad = [f.name for f, _, _, ok in found if not ok]
    if bad:
        raise InputError(f"{parts}: corrupt result part(s) {', '.join(bad)}; run the same "
                         "'linescan sweep' again to recompute them")
    frames = [pd.read_parquet(f).assign(_part=f.name) for f, _, _, _ in found]
    df = pd.concat(frames, ignore_index=True)
    key = ["point", "trial", "data", "method"]
    df = df.drop_duplicates(subset=[c for c in df.columns if c != "_part"])
    clash = df[df.duplicated(key, keep=False)]
    if len(clash):
        r = clash.iloc[0]
        names = sorted(set(clash[(clash["point"] == r["point"]) & (clash["trial"] == r["trial"])]
                           ["_part"]))
        raise InputError(f"{parts}: parts {', '.join(names)} disagree about point {r['point']} "
                         f"trial {r['trial']}; remove the wrong one and run the sweep again")
    df = df.drop(columns="_part")
    return df.sort_values(list(KEY_COLUMNS[2:])).reset_index(drop=True)


def summary_line(result: dict) -> str:
    return (f"sweep {result['config']} ({result['data']}): {result['n_points']} points x "
            f"{result['n_trials']} trials, {result['chunks_run']} chunks run, "
            f"{result['rows']} rows in {result['out']}/results.parquet "
            f"({result['seconds']:.1f} s)")

