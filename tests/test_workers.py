"""Worker pools end with their parent (calib.workers): the kill test of issue 17 item 4.

``linescan plan`` runs its searches in a process pool. The test starts it in a session of
its own, waits for its workers, ends the parent (SIGTERM, SIGKILL or SIGINT) and checks,
from ``/proc``, that no process of that session is alive 5 s later (polled: the test
ends as soon as none is).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


def _procs() -> list[tuple[int, int, int, str]]:
    """``(pid, ppid, pgid, state)`` of every process, from ``/proc/PID/stat``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:                      # gone meanwhile
            continue
        state, ppid, pgid = stat[stat.rindex(")") + 2:].split()[:3]
        out.append((int(d.name), int(ppid), int(pgid), state))
    return out


def _alive_in_group(pgid: int, but: int | None = None) -> list[int]:
    return [p for p, _, g, st in _procs() if g == pgid and st != "Z" and p != but]


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")[:120]
    except OSError:
        return "?"


def _left_after(pgid: int, grace_s: float = 5.0) -> list[int]:
    """The processes of group ``pgid`` still alive ``grace_s`` after its leader ended
    (polled: none left returns at once)."""
    deadline = time.monotonic() + grace_s
    while (left := _alive_in_group(pgid)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def _children(pid: int) -> list[int]:
    return [p for p, pp, _, st in _procs() if pp == pid and st != "Z"]


def _start(argv) -> subprocess.Popen:
    """``linescan *argv`` in a process group of its own, once 2 workers run in that group."""
    cmd = [sys.executable, "-m", "experiments.cli_main", *argv]
    # SIGINT's default disposition in the command even if this process ignores it (a suite
    # started in the background by a shell without job control does; the child inherits it)
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[1],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True,           # its own process group
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while len(_alive_in_group(proc.pid, but=proc.pid)) < 2:
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"{argv[0]} started no workers (rc {proc.poll()}): "
                        f"{proc.stderr.read().decode()[-500:]}")
        time.sleep(0.2)
    return proc


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL, signal.SIGINT])
def test_plan_workers_end_with_their_parent(tmp_path, sig):
    # 2 starts in 2 workers, long enough to be killed mid-search
    proc = _start(["plan", "--translations", "3", "--starts", "2", "--maxiter", "5000",
                   "--no-bias", "--out", str(tmp_path / "p.toml")])
    workers = _children(proc.pid)
    os.kill(proc.pid, sig)
    proc.wait(timeout=30)
    left = _left_after(proc.pid)
    for p in left:                           # do not leave them to the next test
        os.kill(p, signal.SIGKILL)
    assert not left, f"after {sig.name} to plan (workers {workers}): {left} still alive"
    if sig == signal.SIGINT:                 # an interrupt, said as such, not a traceback
        err = proc.stderr.read().decode()
        assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err


@pytest.mark.slow
@pytest.mark.parametrize("when", ["starting", "running"])
def test_sweep_workers_end_with_their_parent(tmp_path, when):
    """dask's local workers watch their parent themselves (a pipe from it); SIGKILL is
    the hard case. ``starting``: killed as soon as the first process of its cluster
    exists, while dask still starts it; ``running``: once a part is written."""
    (tmp_path / "cfg.toml").write_text('name = "t"\nseed = 1\ntrials = 1\n[[sweep]]\n'
                                       'name = "s"\nparam = "pixel_sigma_px"\n'
                                       'values = [0.1, 0.2]\nanalytic_sigma_px = "$x"\n'
                                       'analytic_only = true\n')
    cmd = [sys.executable, "-m", "experiments.cli_main", "sweep", str(tmp_path / "cfg.toml"),
           "--out", str(tmp_path / "sw"), "--data", "analytic", "--workers", "2",
           "--trials", "5000", "--quiet"]
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[1],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    if when == "starting":
        while not _alive_in_group(proc.pid, but=proc.pid):
            assert time.monotonic() < deadline and proc.poll() is None, "no cluster started"
            time.sleep(0.05)
    else:
        while not list((tmp_path / "sw" / "results.parquet").glob("part-*.parquet")):
            assert time.monotonic() < deadline and proc.poll() is None, "no part written"
            time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    left = _left_after(proc.pid)
    cmds = [_cmdline(p) for p in left]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"after SIGKILL to sweep ({when}): {left} still alive: {cmds}"


def test_a_worker_whose_parent_is_gone_exits():
    """The race before prctl: a worker that finds its parent gone exits at once."""
    code = ("import os; from calib.workers import die_with_parent; "
            "die_with_parent(os.getppid() + 10**6); print('still here')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 1 and "still here" not in r.stdout


def test_an_interrupted_pool_has_joined_its_manager_thread_when_it_reraises():
    """Python 3.11's concurrent.futures wakes a pool's manager thread at exit without its
    lock; a manager still closing its pipes then made `linescan plan`'s Ctrl-C print
    "OSError: Bad file descriptor" after "interrupted" (seen once in CI). The pool's
    workers are terminated and its manager joined before the exception goes on."""
    import threading

    from calib.workers import process_pool

    with pytest.raises(KeyboardInterrupt):
        with process_pool(2) as pool:
            pool.submit(time.sleep, 30)
            time.sleep(0.5)
            raise KeyboardInterrupt
    assert not [t for t in threading.enumerate()
                if type(t).__name__ == "_ExecutorManagerThread" and t.is_alive()]


WORKERS_CTRL_C = """
import multiprocessing, os, signal, sys, time
from calib.workers import process_pool
with process_pool(2) as pool:
    fut = pool.submit(time.sleep, 1.5)      # one worker busy, the other idle
    time.sleep(0.7)
    for p in multiprocessing.active_children():
        os.kill(p.pid, signal.SIGINT)       # what a terminal's Ctrl-C sends them
    print("job:", fut.result())
"""


def test_workers_leave_a_terminals_ctrl_c_to_their_parent():
    """A terminal's Ctrl-C reaches the whole process group. The workers ignore it (their
    parent handles it and terminates them): the busy worker's job completes and the idle
    one prints no traceback. Before, the busy worker's job ended in KeyboardInterrupt
    and the idle worker printed one from ``call_queue.get``."""
    r = subprocess.run([sys.executable, "-c", WORKERS_CTRL_C], capture_output=True, text=True,
                       timeout=60, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0 and "job: None" in r.stdout, r.stderr[-2000:]
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
