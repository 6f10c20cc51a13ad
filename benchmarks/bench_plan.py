"""Benchmark: ``linescan plan`` for 7 translations of 8 rods (target <= 30 s on 2 cores).

Times :func:`calib.plan.plan_layout` on the default rig (the search behind
``linescan plan``, with its defaults), and beside it the baselines the search is
built from: one batched :func:`calib.layout_score.score_batch` of a DE population
(the bias from the tables), the same layouts scored one at a time, the tables'
build, and one exact-model :func:`calib.layout_score.score_layout`. Prints wall
times, evaluations and ratios.

    .venv/bin/python benchmarks/bench_plan.py [--translations 7] [--gap-px 10]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from calib.layout_bias import LoneTable, ShadowTable
from calib.layout_score import field_grid, score_batch, score_layout
from calib.plan import plan_layout
from calib.plan_rig import read_rig, zigzag_placement


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--translations", type=int, default=7)
    ap.add_argument("--gap-px", type=float, default=10.0)
    ap.add_argument("--bias-bound-px", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=20, help="repeats of the batch evaluation")
    args = ap.parse_args(argv)
    rig = read_rig(translations=args.translations)
    n = rig.translations
    zz = zigzag_placement(rig, n)
    kw = dict(gap_px=args.gap_px, bias_limit_px=args.bias_bound_px)
    score_layout(rig, zz, with_tables=False, **kw)          # warm up (imports, numba)
    (x_lo, x_hi), (y_lo, y_hi) = rig.field_mm
    x_max = x_hi - (rig.rods - 1) * rig.spacing_mm
    t0 = time.perf_counter()
    shadow = ShadowTable(rig.cameras, rig.illumination, rig.rods, rig.spacing_mm,
                         (x_lo, x_max), (y_lo, y_hi), workers=min(2, os.cpu_count() or 1))
    lone = LoneTable(rig.cameras, rig.illumination, (x_lo, x_hi), (y_lo, y_hi))
    field = field_grid(rig)
    t_tables = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    pop = np.column_stack([rng.uniform(x_lo, x_max, (112, n)),
                           rng.uniform(y_lo, y_hi, (112, n))]).reshape(112, 2, n)
    pop = pop.transpose(0, 2, 1)                              # (112, n, 2), a DE population
    t = np.empty(args.repeats)
    for i in range(args.repeats):
        t0 = time.perf_counter()
        score_batch(rig, pop, bias_table=shadow, lone_table=lone, field=field, **kw)
        t[i] = time.perf_counter() - t0
    batch = float(np.median(t))
    t0 = time.perf_counter()
    for P in pop[:20]:
        score_batch(rig, P[None], bias_table=shadow, lone_table=lone, field=field, **kw)
    single = (time.perf_counter() - t0) / 20
    t0 = time.perf_counter()
    score_layout(rig, zz, with_tables=False, **kw)
    t_exact = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = plan_layout(rig, seed=0, **kw)
    wall = time.perf_counter() - t0
    print(f"plan {n} translations x {rig.rods} rods: {wall:.2f} s wall, {res.nfev} evaluations "
          f"(target <= 30 s)")
    print(f"tables: {t_tables:.2f} s (shadow: {shadow.n_modelled} of "
          f"{shadow.values.shape[0] * shadow.values.shape[1]} nodes modelled); one exact-model "
          f"score: {t_exact * 1e3:.1f} ms")
    print(f"one evaluation: {batch / len(pop) * 1e3:.3f} ms in a batch of {len(pop)}, "
          f"{single * 1e3:.3f} ms alone (batch speed-up {single * len(pop) / batch:.1f}x); "
          f"plan / batched evaluation = {wall * len(pop) / batch:.0f}")
    print(res.comparison().to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print("the plan:", "no worse than the zigzag in any predicted figure"
          if not res.worse_than_reference() else f"worse in {res.worse_than_reference()}")
    return 0 if wall <= 30.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
