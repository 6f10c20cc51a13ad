"""One owner at a time for an output folder: an advisory ``fcntl`` lock file inside it.

SYNOPSIS::

    from calib.dirlock import folder_lock
    with folder_lock("out/noise", what="sweep"):     # InputError if another process holds it
        ...                                           # write into out/noise

The lock is ``DIR/.linescan.lock``, held with ``flock(LOCK_EX | LOCK_NB)`` for as
long as the ``with`` block runs, and removed at its end. The kernel drops the lock
when the process ends, even when killed, so a crashed run never leaves a folder
locked (the file it leaves behind is free to take). The file holds the owner's pid,
for the message.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

from .errors import InputError

__all__ = ["folder_lock", "LOCK_NAME"]

LOCK_NAME = ".linescan.lock"


@contextlib.contextmanager
def folder_lock(directory, what: str = "run"):
    """Hold ``directory``'s lock for the ``with`` block; the folder must exist.

    Raises
    ------
    InputError
        Another process holds the lock (the message names the folder and its pid).
    OSError
        The lock file cannot be created (filename: the lock file).
    """
    path = Path(directory) / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise InputError(f"{directory} is in use by another {what} (pid {owner}); wait for "
                             "it to finish or choose another output folder") from None
        try:       # the previous owner may have removed the file between our open and flock
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        try:
            os.unlink(path)   # while still locked: a waiting opener then sees a new inode
        except FileNotFoundError:
            pass
        os.close(fd)          # releases the lock
