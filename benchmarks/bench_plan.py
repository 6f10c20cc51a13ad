"""Benchmark: ``linescan plan`` for 7 translations of 8 rods (target <= 30 s on 2 cores).

Times :func:`calib.plan.plan_layout` on the default rig (the search behind
``linescan plan``), and beside it the baseline: one :func:`calib.plan.score_layout`
of the zigzag as the search evaluates it (shadow bias from the
:class:`calib.layout_bias.ShadowTable`), so the ratio says how many evaluations
the search costs; also the table's build time and one exact-model score.
Prints wall time, evaluations and the ratio.

    .venv/bin/python benchmarks/bench_plan.py [--translations 7] [--gap-px 15]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from calib.layout_bias import ShadowTable
from calib.plan import plan_layout, score_layout
from calib.plan_rig import read_rig, zigzag_placement


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--translations", type=int, default=7)
    ap.add_argument("--gap-px", type=float, default=15.0)
    ap.add_argument("--repeats", type=int, default=200, help="repeats of the single evaluation")
    args = ap.parse_args(argv)
    rig = read_rig(translations=args.translations)
    zz = zigzag_placement(rig)
    score_layout(rig, zz, with_tables=False)          # warm up (imports, numba)
    (x_lo, x_hi), y = rig.field_mm
    t0 = time.perf_counter()
    table = ShadowTable(rig.cameras, rig.illumination, rig.rods, rig.spacing_mm,
                        (x_lo, x_hi - (rig.rods - 1) * rig.spacing_mm), y)
    t_table = time.perf_counter() - t0
    t = np.empty(args.repeats)
    for i in range(args.repeats):                   # one evaluation of the search
        t0 = time.perf_counter()
        score_layout(rig, zz, gap_px=args.gap_px, bias_table=table, with_tables=False)
        t[i] = time.perf_counter() - t0
    one = float(np.median(t))
    t0 = time.perf_counter()
    score_layout(rig, zz, gap_px=args.gap_px, with_tables=False)
    t_exact = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = plan_layout(rig, gap_px=args.gap_px, seed=0)
    wall = time.perf_counter() - t0
    print(f"plan {args.translations} translations x {rig.rods} rods: {wall:.2f} s wall, "
          f"{res.nfev} evaluations (target <= 30 s)")
    print(f"shadow-bias table: {t_table:.2f} s ({table.n_modelled} of "
          f"{table.values.shape[0] * table.values.shape[1]} nodes modelled); one score with "
          f"the exact bias model: {t_exact * 1e3:.1f} ms")
    print(f"one search evaluation (baseline): {one * 1e3:.3f} ms; plan / evaluation = "
          f"{wall / one:.0f}; overhead per evaluation {(wall / res.nfev - one) * 1e3:.3f} ms")
    print(res.comparison().to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    return 0 if wall <= 30.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
