"""Run every benchmark in turn (``make bench``); each prints its figures and ratios.

    .venv/bin/python benchmarks/run_all.py [--only calibrate,measure,render]

Each benchmark runs in its own process, so one's JIT caches and threads do not
colour another's timings.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHMARKS = {
    "calibrate": "bench_calibrate.py",   # full calibration vs plain least_squares
    "measure": "bench_measure.py",       # 1e6 pairs vs a numpy copy pass
    "measure_cli": "bench_measure_cli.py",   # linescan measure, 1e6 rows vs bare pyarrow
    "plan": "bench_plan.py",             # plan 7 translations x 8 rods <= 30 s
    "render": "bench_render.py",         # lines and data set vs bare mi.render
    "frozen": "bench_frozen.py",         # a line frozen vs traced afresh, by spp
    "rod_bias": "bench_rod_bias.py",     # rod-centre model and corrected calibration
    "bias_loop": "bench_bias_loop.py",   # corrected vs uncorrected calibration, by stage
    "reproduce": "bench_reproduce.py",   # reproduce cold/warm, serial vs parallel
    "profile": "profile_reproduce.py",   # reproduce's CPU time by stage
    "compile": "bench_compile.py",       # the set-up's cold compile of the kernels
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(BENCHMARKS),
                    help="comma-separated subset of: " + ", ".join(BENCHMARKS))
    args = ap.parse_args(argv)
    failed = []
    for name in args.only.split(","):
        if name not in BENCHMARKS:
            ap.error(f"unknown benchmark {name!r}")
        print(f"\n=== {name} ===", flush=True)
        rc = subprocess.call([sys.executable, str(HERE / BENCHMARKS[name])])
        if rc:
            failed.append(name)
    if failed:
        print(f"\nfailed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
