"""``linescan reproduce`` (rendered) end to end: cold and warm cache, serial and parallel.

Run: ``.venv/bin/python benchmarks/bench_reproduce.py [--trials N] [--workers 1,2]``
(``make bench`` runs it with the defaults). For each worker count W it times two whole
``linescan reproduce --workers W`` processes side by side in the same run:

* **cold**: an empty render cache (``LINESCAN_CACHE`` a fresh folder): every line rendered;
* **warm**: the same command again on that cache: no line rendered, only noise, detection,
  calibration and the reports.

``W = 1`` is the baseline (trials one after another in one process, Dr.Jit on every
core); ``W = 2`` runs trials in two processes with one Dr.Jit thread each. Targets
(2 cores): warm <= 20 s, cold <= 40 s. The reports of every run must be
identical (``trials.csv`` compared byte for byte), which this script checks too.

``--rig RIG`` and ``--compare-layout LAYOUT`` pass through to ``linescan reproduce``
(default: its own defaults, i.e. the comparison with the zigzag, which renders a
second layout when the rig's own is not the zigzag; ``none`` times the rig's own only).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINESCAN = [sys.executable, "-c", "import sys; from experiments.cli_main import main; "
            "sys.exit(main(sys.argv[1:]))"]


def _run(reports: Path, cache: Path, trials: int, workers: int, extra=()) -> float:
    env = dict(os.environ, LINESCAN_CACHE=str(cache))
    env.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    t0 = time.perf_counter()
    subprocess.run(LINESCAN + ["reproduce", "--data", "rendered", "--quiet", "--trials",
                               str(trials), "--workers", str(workers), "--reports",
                               str(reports), *extra], check=True, env=env, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10, help="trials (default 10, as reproduce)")
    ap.add_argument("--workers", default="1,2", help="worker counts to compare (default 1,2)")
    ap.add_argument("--rig", default=None, help="rig TOML (default: the default rig)")
    ap.add_argument("--compare-layout", default=None, help="as linescan reproduce")
    args = ap.parse_args(argv)
    counts = [int(w) for w in args.workers.split(",")]
    extra = [*(["--rig", str(Path(args.rig).resolve())] if args.rig else []),
             *(["--compare-layout", args.compare_layout] if args.compare_layout else [])]
    print(f"linescan reproduce --data rendered --trials {args.trials} {' '.join(extra)}; "
          f"{os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"   {'workers':>7} {'cold s':>8} {'warm s':>8}")
    first = None
    with tempfile.TemporaryDirectory() as tmp:
        for w in counts:
            cache = Path(tmp) / f"cache{w}"
            cold = _run(Path(tmp) / f"cold{w}", cache, args.trials, w, extra)
            warm = _run(Path(tmp) / f"warm{w}", cache, args.trials, w, extra)
            print(f"   {w:>7} {cold:>8.1f} {warm:>8.1f}", flush=True)
            for name in (f"cold{w}", f"warm{w}"):
                text = (Path(tmp) / name / "trials.csv").read_bytes()
                first = first or text
                if text != first:
                    print(f"   {name}: trials.csv differs from the first run", file=sys.stderr)
                    return 1
    print("   trials.csv identical in every run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
