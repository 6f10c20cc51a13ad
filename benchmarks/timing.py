"""The benchmarks' timing loops: a median of repeats, and two calls timed back to back.

Each takes the clock to read: ``time.perf_counter`` (wall) or ``time.process_time``
(the process's CPU: steadier on a shared, loaded machine). One warm-up call of each
function first. The scripts import it as ``timing`` (their folder is on ``sys.path``
when run as ``python benchmarks/NAME.py``).
"""

from __future__ import annotations

import time

import numpy as np


def median_time(fn, repeats, clock=time.perf_counter) -> float:
    """Median time of ``fn()`` over ``repeats`` calls, s."""
    fn()
    t = np.empty(repeats)
    for i in range(repeats):
        t0 = clock()
        fn()
        t[i] = clock() - t0
    return float(np.median(t))


def paired_times(fa, fb, repeats, clock=time.perf_counter):
    """``fa()`` and ``fb()`` timed back to back in each repeat, so that both see the same
    load (a ratio of separate medians moved by ±40 % between runs here): the medians of
    each, s, and the per-repeat ratios ``tb / ta``, shape (repeats,)."""
    fa(), fb()
    ta, tb = np.empty(repeats), np.empty(repeats)
    for i in range(repeats):
        t0 = clock()
        fa()
        t1 = clock()
        fb()
        ta[i], tb[i] = t1 - t0, clock() - t1
    return float(np.median(ta)), float(np.median(tb)), tb / ta
