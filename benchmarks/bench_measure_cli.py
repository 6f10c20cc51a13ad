"""Benchmark: ``linescan measure`` of a 10^6-row pairs file as a whole process.

Run: ``.venv/bin/python benchmarks/bench_measure_cli.py [--n 1000000] [--repeats 3]``

Each run is a fresh process under ``/usr/bin/time -v`` (wall time, user + system CPU,
peak RSS), interleaved so that machine noise hits them alike; medians are printed:

* ``baseline`` — a bare pyarrow read and write of the same CSV
  (``pyarrow.csv.write_csv(pyarrow.csv.read_csv(IN), OUT)``), interpreter start included;
* ``measure csv`` — ``linescan measure MODEL PAIRS.csv --out POINTS.csv`` (the CLI's own
  code path: :mod:`calib.pairs_io`, :meth:`StereoModel.measure`, the uncertainty);
* ``measure parquet`` — the same with ``.parquet`` in and out.

The model is calibrated from Table 1's synthetic observations; the pairs carry two
extra columns (an integer id and a text tag) that must come through. Targets: 5 s and
400 MB for ``measure csv`` and ``measure parquet`` (issue 18). On a shared, loaded
machine the CPU time (user + system) is the steadier figure of the code's own cost.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LINESCAN = [sys.executable, "-m", "experiments.cli_main"]


def make_inputs(d: Path, n: int) -> tuple[Path, Path, Path]:
    import pandas as pd

    from calib import calibrate, save_model, synthetic
    obs = synthetic.observe(synthetic.table1_rig(), synthetic.target_points(), 0.43,
                            np.random.default_rng(20220621))
    model = calibrate(obs)
    save_model(model, d / "model.json")
    rng = np.random.default_rng(1)
    X, Y = rng.uniform(-500, 500, n), rng.uniform(-400, 400, n)
    df = pd.DataFrame({"id": np.arange(n), "u1": model.project(1, X, Y) + rng.normal(0, .4, n),
                       "u2": model.project(2, X, Y) + rng.normal(0, .4, n),
                       "tag": np.where(np.arange(n) % 2 == 0, "a", "b")})
    df.to_csv(d / "pairs.csv", index=False)
    df.to_parquet(d / "pairs.parquet", index=False)
    return d / "model.json", d / "pairs.csv", d / "pairs.parquet"


def timed(cmd) -> dict:
    """Run ``cmd`` under /usr/bin/time -v; wall, cpu (s) and peak RSS (MB)."""
    r = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True,
                       cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    if r.returncode:
        raise RuntimeError(f"{cmd} failed: {r.stderr[-2000:]}")
    f = dict(re.findall(r"^\s*(.+?): (.+)$", r.stderr, re.M))
    h, m, s = (["0"] + f["Elapsed (wall clock) time (h:mm:ss or m:ss)"].split(":"))[-3:]
    return {"wall": int(h) * 3600 + int(m) * 60 + float(s),
            "cpu": float(f["User time (seconds)"]) + float(f["System time (seconds)"]),
            "rss": int(f["Maximum resident set size (kbytes)"]) / 1024}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="pairs")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each (median)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        model, csv, pq = make_inputs(d, a.n)
        runs = {
            "baseline": [sys.executable, "-c", "import sys, pyarrow.csv as c; "
                         "c.write_csv(c.read_csv(sys.argv[1]), sys.argv[2])", str(csv),
                         str(d / "base.csv")],
            "measure csv": [*LINESCAN, "measure", str(model), str(csv), "--out",
                            str(d / "points.csv")],
            "measure parquet": [*LINESCAN, "measure", str(model), str(pq), "--out",
                                str(d / "points.parquet")],
        }
        timed(runs["measure csv"])                      # numba cache warm
        res = {k: [] for k in runs}
        for _ in range(a.repeats):
            for k, cmd in runs.items():
                res[k].append(timed(cmd))
    med = {k: {q: float(np.median([r[q] for r in v])) for q in ("wall", "cpu", "rss")}
           for k, v in res.items()}
    b = med["baseline"]
    print(f"{a.n} pairs, {a.repeats} runs each (median), {os.cpu_count()} CPUs")
    print(f"{'':17s}{'wall s':>8s}{'cpu s':>8s}{'RSS MB':>8s}   ratio to baseline (wall, cpu)")
    for k, m in med.items():
        print(f"{k:17s}{m['wall']:8.2f}{m['cpu']:8.2f}{m['rss']:8.0f}   "
              f"{m['wall'] / b['wall']:5.1f}x {m['cpu'] / b['cpu']:5.1f}x")
    print("targets: measure csv and measure parquet <= 5 s, <= 400 MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
