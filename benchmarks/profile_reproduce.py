"""Where ``linescan reproduce``'s time goes, by stage: a sampling profile of one whole run.

Run: ``.venv/bin/python benchmarks/profile_reproduce.py [--workers 1] [--out FILE.md]
[-- EXTRA REPRODUCE ARGS]``. It calls the CLI's own entry point
(``experiments.cli_main.main(["reproduce", ...])``) in this process, with ``--workers 1``
by default so that every trial runs here and is sampled (worker processes are not), and
writes its reports to a temporary folder. Run it twice: the first run fills the render
cache (``~/.cache/linescan``, or ``$LINESCAN_CACHE``), the second is the warm profile.

A thread samples the main thread's stack every ``--interval`` seconds and charges the
process CPU time used since the last sample (every thread: Dr.Jit's render threads too)
to the stage of the innermost frame that names one (:data:`STAGES`); imports and numba
compilation win wherever they happen. CPU time rather than wall time, so a loaded
machine inflates the figures less; the run's wall time is printed beside them. The
interpreter's own start-up (``python -c pass``) is timed separately.

``--versus SRC`` instead times whole default runs of this checkout and of SRC, alternated.

Figures are serial CPU seconds (one worker); the default ``linescan reproduce`` spreads
the trials over one process per core, so its wall time is lower
(``benchmarks/bench_reproduce.py``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: (path fragment, function name or None for any) -> stage; innermost match wins, but the
#: first rules (imports, numba compilation) win wherever they are on the stack.
OVERRIDES = [
    ("importlib._bootstrap", None, "process start + imports"),
    ("numba/core/dispatcher.py", "_compile_for_args", "numba JIT compile / cache load"),
    ("numba/core/caching.py", None, "numba JIT compile / cache load"),
]
STAGES = [
    ("sim/render.py", "render_lines", "render / cache load"),
    ("sim/noise.py", "apply_sensor", "sensor noise"),
    ("calib/rod_matching.py", "detect_rods", "detect"),
    ("sim/truth.py", "ground_truth", "ground truth"),
    ("calib/bias_correction.py", "observation_bias", "bias correction (rod_bias model)"),
    ("calib/bias_correction.py", "measure_corrected", "measure"),
    ("experiments/metrics.py", "measure_points", "measure"),
    ("experiments/trial.py", "_calibrate_arm", "calibrate"),
    ("experiments/corrected_accuracy.py", "analytic_reference",
     "corrected-accuracy reference (analytic trials)"),
    ("experiments/corrected_accuracy.py", "_reference",
     "corrected-accuracy reference (analytic trials)"),
    ("experiments/result_cache.py", "cached", "cached results (read)"),
    ("experiments/layouts.py", "predictions", "layout predictions"),
    ("experiments/reproduce.py", "_write", "reports / figures"),
    ("experiments/layouts.py", "write", "reports / figures"),
    ("experiments/corrected_accuracy.py", "write", "reports / figures"),
    ("calib/fileio.py", "write_atomic", "reports / figures"),
]
ORDER = ["process start + imports", "numba JIT compile / cache load", "render / cache load",
         "sensor noise", "detect", "ground truth", "calibrate", "bias correction (rod_bias model)",
         "measure", "corrected-accuracy reference (analytic trials)", "cached results (read)",
         "layout predictions",
         "reports / figures", "other"]


def _arm(frame) -> str:
    loc = frame.f_locals
    return f"calibrate {loc.get('method')}{' corrected' if loc.get('corrected') else ''}"


def stage_of(frame) -> str:
    """The stage of a stack whose innermost frame is ``frame``."""
    inner = None
    while frame is not None:
        path, name = frame.f_code.co_filename.replace(os.sep, "/"), frame.f_code.co_name
        for frag, fn, stage in OVERRIDES:
            if frag in path and fn in (None, name):
                return stage
        if inner is None:
            for frag, fn, stage in STAGES:
                if path.endswith(frag) and fn == name:
                    inner = _arm(frame) if stage == "calibrate" else stage
                    break
        frame = frame.f_back
    return inner or "other"


class Sampler(threading.Thread):
    """Charges process CPU time to the main thread's stage every ``interval`` s."""

    def __init__(self, interval: float):
        super().__init__(daemon=True)
        self.interval, self.cpu = interval, defaultdict(float)
        self.stop = threading.Event()
        self.main_id = threading.main_thread().ident

    def run(self):
        last = time.process_time()
        while not self.stop.wait(self.interval):
            now = time.process_time()
            frame = sys._current_frames().get(self.main_id)
            self.cpu[stage_of(frame) if frame is not None else "other"] += now - last
            last = now


def interpreter_start_s(repeat: int = 5) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        ts.append(time.perf_counter() - t0)
    return sorted(ts)[len(ts) // 2]


def whole_runs(src_dirs: list, repeat: int, workers=None) -> dict:
    """Wall and CPU seconds of whole default ``linescan reproduce`` processes of each source
    tree in ``src_dirs`` (this checkout and, e.g., a ``git archive`` of the baseline commit:
    the same interpreter, the same warm render cache), alternated ``repeat`` times; checks
    that every run's reports (all but ``reproduce.json``, which holds the seconds) are
    byte-identical."""
    import resource

    code = "import sys; from experiments.cli_main import main; sys.exit(main(sys.argv[1:]))"
    times, first = {str(d): [] for d in src_dirs}, None
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeat):
            for d in src_dirs:
                out = Path(tmp) / f"r{i}_{len(times[str(d)])}_{Path(d).name}"
                args = ["reproduce", "--quiet", "--reports", str(out)]
                args += [] if workers is None else ["--workers", str(workers)]
                c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-c", code, *args], check=True, cwd=d,
                               stdout=subprocess.DEVNULL, env=dict(os.environ))
                wall = time.perf_counter() - t0
                c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
                times[str(d)].append((wall, cpu))
                text = {f.name: f.read_bytes() for f in sorted(out.iterdir())
                        if f.name != "reproduce.json"}          # it holds the seconds
                first = first or text
                if text != first:
                    raise SystemExit(f"{d}: the reports differ from the first run's")
    return times


def record_compiles() -> list:
    """Record each numba compile of this process from now on: ``[(kernel, signature, CPU s)]``
    (CPU of the whole process while it compiled; a cache load is not recorded)."""
    from numba.core import dispatcher

    rec, orig = [], dispatcher.Dispatcher.compile

    def compile(self, sig):
        c0, n = time.process_time(), len(self.overloads)
        out = orig(self, sig)
        if len(self.overloads) > n and self._cache_misses.get(sig, 0):
            rec.append((f"{self.py_func.__module__}.{self.py_func.__qualname__}", str(sig),
                        time.process_time() - c0))
        return out

    dispatcher.Dispatcher.compile = compile
    return rec


def breakdown(cpu: dict) -> list[tuple[str, float]]:
    """Stages in :data:`ORDER` (calibrate split per arm), with their CPU seconds."""
    out = []
    for stage in ORDER:
        if stage == "calibrate":
            out += sorted((k, v) for k, v in cpu.items() if k.startswith("calibrate "))
        elif stage in cpu:
            out.append((stage, cpu[stage]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", default="1", help="passed to reproduce (default 1)")
    ap.add_argument("--interval", type=float, default=0.005, help="sampling period, s")
    ap.add_argument("--out", default=None, help="also write the breakdown to this markdown")
    ap.add_argument("--versus", default=None, metavar="SRC",
                    help="instead: time whole default runs of this checkout and of the source "
                         "tree SRC (e.g. the baseline commit's git archive), alternated")
    ap.add_argument("--repeat", type=int, default=2, help="--versus runs of each (default 2)")
    ap.add_argument("--compiles", action="store_true",
                    help="also list every numba kernel compiled, with its signature and CPU s")
    ap.add_argument("extra", nargs="*", help="more linescan reproduce arguments (after --)")
    args = ap.parse_args(argv)
    from sim.mitsuba_env import LLVM_LIBRARY
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", LLVM_LIBRARY)
    if args.versus:
        times = whole_runs([ROOT, Path(args.versus).resolve()], args.repeat)
        lines = [f"whole `linescan reproduce` (default workers, warm cache), {os.cpu_count()} "
                 f"cores, load average {os.getloadavg()[0]:.1f}; alternated runs, "
                 "reports byte-identical in all (but the seconds in reproduce.json)", "",
                 "| source | wall s | CPU s |", "|---|---|---|"]
        for d, ts in times.items():
            lines.append(f"| {d} | {', '.join(f'{w:.1f}' for w, _ in ts)} | "
                         f"{', '.join(f'{c:.1f}' for _, c in ts)} |")
        print("\n".join(lines))
        if args.out:
            Path(args.out).write_text("\n".join(lines) + "\n")
        return 0
    start = interpreter_start_s()
    compiles = record_compiles() if args.compiles else None
    sampler = Sampler(args.interval)
    t0, c0 = time.perf_counter(), time.process_time()
    sampler.start()
    with tempfile.TemporaryDirectory() as tmp:
        from experiments.cli_main import main as linescan
        rc = linescan(["reproduce", "--quiet", "--workers", args.workers, "--reports", tmp,
                       *args.extra])
    sampler.stop.set()
    sampler.join()
    wall, cpu_total = time.perf_counter() - t0, time.process_time() - c0
    rows = breakdown(sampler.cpu)
    lines = [f"linescan reproduce --workers {args.workers} {' '.join(args.extra)}: "
             f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; wall "
             f"{wall:.1f} s, CPU {cpu_total:.1f} s (+ interpreter start {start:.2f} s wall)",
             "", "| stage | CPU s | share |", "|---|---:|---:|"]
    total = sum(v for _, v in rows) or 1.0
    lines += [f"| {k} | {v:.1f} | {100 * v / total:.0f} % |" for k, v in rows]
    lines.append(f"| **sampled total** | **{total:.1f}** | |")
    if compiles is not None:
        lines += ["", "| numba kernel compiled | CPU s | signature |", "|---|---:|---|"]
        lines += [f"| {k} | {c:.2f} | `{sig[:90]}` |"
                  for k, sig, c in sorted(compiles, key=lambda r: -r[2]) if c >= 0.1]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return rc


if __name__ == "__main__":
    sys.exit(main())
