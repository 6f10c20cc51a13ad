"""Regenerate the regression values: ``python -m tests.regression.regenerate`` (``make
regen-regression``).

Default: score the committed images (:func:`tests.regression.dataset.score`, deterministic)
and write ``expected.json``, the values ``test_regression.py`` holds the code to
exactly. Run it after a change that is meant to move the results, and say why in the
commit.

``--render`` (slow, minutes): re-render the data set (:mod:`tests.regression.dataset`
describes the layout) for ``K`` seeds first. Seed 0's images are stored; every seed is
scored and ``metadata.json`` records each value over all ``K`` seeds, from which the
statistical test takes its mean and spread (``TOL_SIGMAS`` sd).

Settings: the default rig, except ``sensor.rows = ROWS`` (16 rows per frame instead
of the paper's 300, so that the committed PNGs stay small — this makes the detection
noisier than the default rig, not less representative of the code paths) and ``SPP``
samples per pixel.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from tests.regression.dataset import DATA, EXPECTED, METRICS, score

ROWS = 16
SPP = 64
SEEDS = (1001, 1002, 1003, 1004, 1005, 1006)
TOL_SIGMAS = 4.0


def render_set(out: Path, seed: int) -> None:
    """Render the three folders of one data set into ``out``."""
    from calib.rig import load_rig
    from experiments import protocol
    from sim.render import render_dataset, render_points

    rig = load_rig(overrides={"sensor.rows": ROWS})
    render_dataset(rig, out / "calib_wang2022", spp=SPP, seed=seed, progress=False)
    loc = protocol.calibration_points("ma2014")[["X_w", "Y_w"]].to_numpy().tolist()
    single = rig.with_overrides({"target": {"rods": 1, "placement": loc}})
    render_dataset(single, out / "calib_ma2014", spp=SPP, seed=seed, progress=False)
    render_points(rig, protocol.TEST_POINTS_MM, spp=SPP, seed=seed, out_dir=out / "test_points")


def regenerate(dest: Path = DATA, seeds=SEEDS) -> dict:
    """Render and score ``seeds``; store the first seed's data and the metadata in ``dest``."""
    t0 = time.perf_counter()
    scores = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, seed in enumerate(seeds):
            d = Path(tmp) / f"s{seed}"
            render_set(d, seed)
            scores.append(score(d))
            print(f"seed {seed}: wang2022 RMS X {scores[-1]['wang2022']['rms_x_mm']:.3f} mm, "
                  f"ma2014 {scores[-1]['ma2014']['rms_x_mm']:.3f} mm")
            if i == 0:
                if dest.exists():
                    shutil.rmtree(dest)
                shutil.copytree(d, dest)
    rec = {}
    for group in ("detection", "wang2022", "ma2014"):
        keys = METRICS if group != "detection" else ("rms_px",)
        rec[group] = {}
        for k in keys:
            vals = np.array([s[group][k] for s in scores], float)
            sd = float(np.std(vals, ddof=1))
            rec[group][k] = {"value": float(vals[0]), "sd_over_seeds": sd,
                             "all_seeds": vals.tolist()}
    meta = {"generator": "python -m tests.regression.regenerate", "seeds": list(seeds),
            "stored_seed": seeds[0], "rows": ROWS, "spp": SPP, "tol_sigmas": TOL_SIGMAS,
            "n_obs_wang2022": scores[0]["detection"]["n_obs"], "recorded": rec,
            "seconds": round(time.perf_counter() - t0, 1)}
    from calib.fileio import write_atomic
    write_atomic(dest / "metadata.json", json.dumps(meta, indent=1) + "\n")
    return meta


def write_expected(data_dir: Path = DATA) -> Path:
    """Score the committed images of ``data_dir`` and write its ``expected.json``."""
    from calib.fileio import write_atomic

    got = score(data_dir)
    path = Path(data_dir) / EXPECTED.name
    write_atomic(path, json.dumps({"generator": "python -m tests.regression.regenerate",
                                   "score": got}, indent=1, allow_nan=False) + "\n")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.regression.regenerate",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--dest", default=str(DATA), help=f"data folder (default {DATA})")
    ap.add_argument("--render", action="store_true",
                    help="re-render the images for every seed first (slow) and rewrite "
                         "metadata.json's spread over seeds")
    args = ap.parse_args(argv)
    if args.render:
        meta = regenerate(Path(args.dest))
        size = sum(f.stat().st_size for f in Path(args.dest).rglob("*") if f.is_file())
        print(f"rendered {args.dest} ({size / 1e6:.2f} MB) in {meta['seconds']} s")
    path = write_expected(Path(args.dest))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
