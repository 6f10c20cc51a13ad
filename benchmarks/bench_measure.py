"""Benchmark: triangulating 10^6 pixel pairs (Eq. 16) against one numpy copy pass.

Run: ``.venv/bin/python benchmarks/bench_measure.py [--n 1000000] [--repeats 15]``

Three things are timed on the same input, interleaved so that machine noise
hits them alike, and the median of the repeats is printed:

* ``copy pass`` — the baseline: one numpy pass that copies
  the same input and output arrays, ``a = u1.copy(); b = u2.copy();
  X = np.empty_like(u1); Y = np.empty_like(u1); X[:] = a; Y[:] = b``;
* ``triangulate`` — :func:`calib.triangulate.triangulate` (the fused numba
  kernel, what ``StereoModel.measure`` runs), Table 1 rig with its Eq. 7
  distortion, outputs freshly allocated as a user gets them;
* ``model.measure`` — :meth:`calib.stereo.StereoModel.measure` of a model calibrated
  from Table 1's synthetic observations (its lens passed as ``lens_coeffs``), on the
  pairs of the same points through that model;
* ``reference`` — :func:`tests.helpers.triangulate_reference`, the same in
  plain numpy.

Target: ``model.measure`` ≤ 5× the copy pass. Numba is warmed up (compiled, or
loaded from its cache) before timing. Each ratio is printed against the copy pass
interleaved with it and against the copy pass run alone; on a shared, loaded machine
the memory-bound copy pass and the compute-bound kernel slow down differently, so
read the two together.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numba
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from calib import calibrate, synthetic  # noqa: E402
from calib.model import TABLE1, project  # noqa: E402
from calib.triangulate import triangulate  # noqa: E402
from tests.helpers import triangulate_reference  # noqa: E402


def copy_pass(u1, u2):
    """The baseline: copy both inputs and write both outputs, one numpy pass."""
    a = u1.copy()
    b = u2.copy()
    X = np.empty_like(u1)
    Y = np.empty_like(u1)
    X[:] = a
    Y[:] = b
    return X, Y


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="number of pixel pairs")
    ap.add_argument("--repeats", type=int, default=15, help="timed repeats (median)")
    ap.add_argument("--reference-repeats", type=int, default=3,
                    help="repeats of the slow plain-numpy reference")
    args = ap.parse_args(argv)

    cam1, cam2 = TABLE1
    rng = np.random.default_rng(1)
    X_w = rng.uniform(-500.0, 500.0, args.n)
    Y_w = rng.uniform(-400.0, 400.0, args.n)
    u1, u2 = project(cam1, X_w, Y_w), project(cam2, X_w, Y_w)

    obs = synthetic.observe(TABLE1, synthetic.target_points(), 0.43,
                            np.random.default_rng(20220621))
    model = calibrate(obs)
    v1, v2 = model.project(1, X_w, Y_w), model.project(2, X_w, Y_w)
    model.measure(v1, v2)

    t0 = time.perf_counter()
    triangulate(cam1, cam2, u1[:10], u2[:10])
    triangulate(cam1, cam2, u1, u2)                     # both kernels warmed up
    warm = time.perf_counter() - t0

    runs = {"copy pass": lambda: copy_pass(u1, u2),
            "triangulate": lambda: triangulate(cam1, cam2, u1, u2),
            "model.measure": lambda: model.measure(v1, v2)}
    times = {k: [] for k in runs}
    for _ in range(args.repeats):
        for name, f in runs.items():
            t = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t)
    # the copy pass alone, back to back: the allocator then recycles its own pages,
    # which makes it faster than when interleaved: the stricter baseline
    alone = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        copy_pass(u1, u2)
        alone.append(time.perf_counter() - t)
    ref = []
    for _ in range(args.reference_repeats):
        t = time.perf_counter()
        X_ref, Y_ref = triangulate_reference(cam1, cam2, u1, u2)
        ref.append(time.perf_counter() - t)
    X, Y = triangulate(cam1, cam2, u1, u2)
    err = max(np.abs(X - X_w).max(), np.abs(Y - Y_w).max())
    diff = max(np.abs(X - X_ref).max(), np.abs(Y - Y_ref).max())

    base = np.median(times["copy pass"])
    base_alone = np.median(alone)
    fused = np.median(times["triangulate"])
    slow = np.median(ref)
    print(f"pairs: {args.n}, repeats: {args.repeats} (median; min in brackets), "
          f"numba warm-up {warm:.2f} s, {numba.get_num_threads()} threads")
    print("                  median        ratio to copy pass (interleaved / alone)")
    print(f"  copy pass     {base * 1e3:9.2f} ms  [{min(times['copy pass']) * 1e3:.2f}]   "
          "interleaved with triangulate")
    print(f"  copy alone    {base_alone * 1e3:9.2f} ms  [{min(alone) * 1e3:.2f}]   back to back")
    print(f"  triangulate   {fused * 1e3:9.2f} ms  [{min(times['triangulate']) * 1e3:.2f}]   "
          f"{fused / base:5.1f}x / {fused / base_alone:5.1f}x")
    meas = np.median(times["model.measure"])
    print(f"  model.measure {meas * 1e3:9.2f} ms  [{min(times['model.measure']) * 1e3:.2f}]   "
          f"{meas / base:5.1f}x / {meas / base_alone:5.1f}x   (target <= 5x)")
    print(f"  reference     {slow * 1e3:9.2f} ms  [{min(ref) * 1e3:.2f}]   "
          f"{slow / base:5.1f}x / {slow / base_alone:5.1f}x   (plain numpy)")
    print(f"  triangulate vs reference: {slow / fused:.1f}x faster")
    print(f"  round-trip error {err:.2e} mm, fused vs reference {diff:.2e} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
