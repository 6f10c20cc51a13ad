"""Worker processes that end with their parent.

SYNOPSIS::

    from calib.workers import process_pool
    with process_pool(4) as pool:                  # fork context by default
        results = list(pool.map(f, jobs))

A worker of :func:`process_pool` asks the kernel for SIGKILL when its parent dies
(Linux ``prctl(PR_SET_PDEATHSIG)``, through ``ctypes``), so a parent ended by SIGKILL,
by SIGTERM's default action or by a crash leaves no worker behind; a worker that finds
its parent already gone (the race before ``prctl``) exits at once. A worker ignores SIGINT
(a terminal's Ctrl-C reaches the whole process group): the parent handles it. On an
exception in the ``with`` block, KeyboardInterrupt (SIGINT) included, the pending jobs are
cancelled and the pool's workers terminated instead of waited for. On systems without
``prctl`` only the last guard applies.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import multiprocessing
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor

#: ``PR_SET_PDEATHSIG`` of ``<linux/prctl.h>``.
PR_SET_PDEATHSIG = 1
#: How long an interrupted pool's manager thread is given to close its pipes, s (ours: it
#: takes milliseconds once its workers are terminated).
SHUTDOWN_WAIT_S = 5.0


def die_with_parent(parent_pid: int) -> bool:
    """Have the kernel SIGKILL this process when its parent ends; True where it can.

    Exits at once when the parent ``parent_pid`` is already gone."""
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            armed = libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent_pid:           # the parent died before prctl took effect
        os._exit(1)
    return armed


def _init_worker(parent_pid: int, initializer, initargs) -> None:
    die_with_parent(parent_pid)
    # SIGINT is the parent's to handle (it terminates the pool); a terminal's Ctrl-C reaches
    # the whole process group, and a worker's KeyboardInterrupt printed a traceback. The
    # fork left SIGINT blocked (_sigint_held): ignored first, so one already pending is
    # discarded, then unblocked
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if initializer is not None:
        initializer(*initargs)


@contextlib.contextmanager
def _sigint_held():
    # SIGINT blocked in this thread meanwhile: a process forked here starts with it
    # blocked, so that it cannot raise KeyboardInterrupt before _init_worker ignores it
    # (a pending one is delivered here once unblocked)
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def process_pool(workers: int, *, start_method: str = "fork", initializer=None,
                 initargs: tuple = ()):
    """A ``ProcessPoolExecutor`` of ``workers`` processes bound to this one (module docstring).

    ``initializer(*initargs)`` runs in each worker after the binding."""
    before = set(multiprocessing.active_children())
    ctx = multiprocessing.get_context(start_method)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                               initargs=(os.getpid(), initializer, initargs))
    try:
        with _sigint_held():   # the first job forks every worker (fork; spawn: the first)
            pool.submit(int)
        yield pool
    except BaseException:
        # the pool's manager thread (Python >= 3.9), joined below for at most
        # SHUTDOWN_WAIT_S, so that it has closed its pipes before exit: Python 3.11's
        # concurrent.futures wakes it at exit through one unlocked, and a close racing that
        # wake printed "OSError: Bad file descriptor" after "interrupted"
        manager = getattr(pool, "_executor_manager_thread", None)
        pool.shutdown(wait=False, cancel_futures=True)
        for p in set(multiprocessing.active_children()) - before:   # this pool's workers
            p.terminate()
        if manager is not None:
            manager.join(timeout=SHUTDOWN_WAIT_S)
        raise
    pool.shutdown(wait=True)


def concat_map(fn, jobs, workers: int, chunksize: int = 1, on_done=None) -> list:
    """``fn(job)`` (a list) for every job, concatenated in the jobs' order: in this process
    for ``workers <= 1``, else in a :func:`process_pool` of ``workers`` processes.
    ``on_done()`` is called after each job (a progress bar)."""
    results = (map(fn, jobs) if int(workers) <= 1 else None)
    out = []
    if results is not None:
        for rows in results:
            out += rows
            if on_done is not None:
                on_done()
        return out
    with process_pool(int(workers)) as pool:
        for rows in pool.map(fn, jobs, chunksize=chunksize):
            out += rows
            if on_done is not None:
                on_done()
    return out


__all__ = ["PR_SET_PDEATHSIG", "SHUTDOWN_WAIT_S", "concat_map", "die_with_parent", "process_pool"]
