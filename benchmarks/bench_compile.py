"""Benchmark: the set-up's cold compile of numba's kernels (``make setup``), by kernel.

Runs the Makefile's ``COMPILE_KERNELS`` step (:func:`experiments.trial_pool.compile_kernels`
and the parallel triangulation kernel) in a fresh process with an empty ``NUMBA_CACHE_DIR``,
as on a fresh clone: every ``make test`` and first ``make reproduce`` of a new machine
pays it. Prints the wall and CPU time of each run (its helper process included). With
``--base TREE`` (another checkout, e.g. ``git archive REV | tar -x -C TREE``) the two
trees run in alternation, each its own source on ``PYTHONPATH``, and the per-pair CPU
ratio is printed.

``--by-kernel`` instead prints, for this tree, each compiled function's own compile time
(its callees' subtracted; numba's ``numba:compile`` events) in both processes, the
largest first: how a kernel that costs seconds to compile is found. (A slice assignment
of an array in a kernel, ``out[k:k + n] = a``, compiles numba's shape-mismatch message,
string code included: ~2-3 s for one such line; ``benchmarks/SUITE.md``, round 8.)

    .venv/bin/python benchmarks/bench_compile.py [--base TREE] [--repeats 3] [--by-kernel]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Each compiled function's own compile time, printed at the end of each process (the
# helper is forked after the listener is registered, so it reports its own share).
_BY_KERNEL = """
import collections, os, time
from numba.core import event
stack, own = [], collections.Counter()
class _Own(event.Listener):
    def on_start(self, e):
        f = e.data["dispatcher"].py_func
        stack.append([f"{f.__module__}.{f.__qualname__}", time.perf_counter(), 0.0])
    def on_end(self, e):
        name, t0, inner = stack.pop()
        dt = time.perf_counter() - t0
        own[name] += dt - inner
        if stack:
            stack[-1][2] += dt
event.register("numba:compile", _Own())
import atexit, multiprocessing.util as mu
MAIN = os.getpid()
def _report():
    tag = "main" if os.getpid() == MAIN else "helper"
    for name, s in own.most_common(15):
        print(f"{tag:6s} {s:6.2f} s  {name}", flush=True)
    print(f"{tag:6s} {sum(own.values()):6.2f} s  in all", flush=True)
def _in_child(_):
    own.clear()                      # the helper's own share only
    mu.Finalize(None, _report, exitpriority=0)   # run by multiprocessing at its exit
atexit.register(_report)
mu.register_after_fork(own, _in_child)
"""


def compile_step() -> str:
    """The Makefile's ``COMPILE_KERNELS`` program (one code path with ``make setup``)."""
    text = (ROOT / "Makefile").read_text()
    m = re.search(r"^export COMPILE_KERNELS := (.*?)(?<!\\)\n", text, re.S | re.M)
    if m is None:
        raise SystemExit("no COMPILE_KERNELS in the Makefile")
    return " ".join(part.strip() for part in m.group(1).split("\\\n"))


def run(tree: Path, prefix: str = "") -> tuple[float, float]:
    """Wall and CPU s (children included) of the compile step of ``tree``, cache empty."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(tree))
        env.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
        before = os.times()
        subprocess.run([sys.executable, "-c", prefix + compile_step()], check=True, env=env,
                       cwd=tree)
        after = os.times()
    cpu = (after.children_user - before.children_user
           + after.children_system - before.children_system)
    return after.elapsed - before.elapsed, cpu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, help="a baseline tree, run in alternation")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--by-kernel", action="store_true",
                    help="each function's own compile time, this tree only")
    args = ap.parse_args(argv)
    if args.by_kernel:
        wall, cpu = run(ROOT, _BY_KERNEL)
        print(f"this tree: {wall:.1f} s wall, {cpu:.1f} s CPU")
        return 0
    print(f"cold compile of the set-up's kernels; {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f}")
    for _ in range(args.repeats):
        wall, cpu = run(ROOT)
        line = f"  this tree {wall:5.1f} s wall {cpu:5.1f} s CPU"
        if args.base is not None:
            b_wall, b_cpu = run(args.base.resolve())
            line += (f"   base {b_wall:5.1f} s wall {b_cpu:5.1f} s CPU   ratio CPU "
                     f"{cpu / b_cpu:.2f}, wall {wall / b_wall:.2f}")
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
