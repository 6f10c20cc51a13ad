"""The one way this project writes a file: atomically, honouring the umask.

SYNOPSIS::

    from calib.fileio import write_atomic
    write_atomic("model.json", text)            # str -> UTF-8
    write_atomic("line.npy", raw_bytes)         # bytes (or any buffer) as they are
    write_atomic_chunks("big.csv", pieces)      # an iterable of bytes, streamed

The data go to a hidden temporary file beside the target, are flushed and
fsync'ed, then ``os.replace`` d over the target, so a reader sees the old file or
the new one, never half of one, and an interrupted write leaves the target as it
was. Errors name the user's path, not the temporary file.

Inside a :class:`calib.outputs.OutputSet` block, a write to one of the set's files is
staged instead and moved in with the rest of the set (:data:`ACTIVE_SET`).
"""

from __future__ import annotations

import contextvars
import hashlib
import os
import tempfile
from pathlib import Path

from . import ledger

__all__ = ["write_atomic", "write_atomic_chunks", "write_beside", "save_figure", "umask_mode",
           "ACTIVE_SET", "new_digest"]

#: The :class:`calib.outputs.OutputSet` being written, if any: an object whose
#: ``stage(path, raw) -> bool`` takes the write (True) or lets it through (False).
ACTIVE_SET: contextvars.ContextVar = contextvars.ContextVar("linescan_output_set", default=None)


def umask_mode(base: int = 0o666) -> int:
    """``base`` less the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return base & ~mask


def write_beside(path, raw, digest=None, durable: bool = True) -> Path:
    """Write ``raw`` (bytes-like, or an iterable of bytes-like chunks written as they come)
    to a new hidden temporary file beside ``path``; return its path.

    The file is ``.NAME.XXXX.tmp`` in ``path``'s folder, flushed, fsync'ed (unless
    ``durable`` is false) and given the umask's mode, ready to be renamed over ``path``.
    ``OSError`` names ``path``; if producing a chunk raises, the temporary file is removed.
    ``digest`` (a ``hashlib`` object), when given, is updated with every chunk, and its
    ``n_bytes`` attribute is set to the file's length.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    chunks = (raw,) if isinstance(raw, bytes | bytearray | memoryview) else raw
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    try:
        n_bytes = 0
        with os.fdopen(fd, "wb") as fh:
            for chunk in chunks:
                n_bytes += fh.write(chunk)
                if digest is not None:
                    digest.update(chunk)
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        os.chmod(tmp, umask_mode())          # mkstemp makes 0600; a plain open() would not
        if digest is not None:
            digest.n_bytes = n_bytes
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
    return Path(tmp)


def write_atomic(path, data: str | bytes, durable: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically; return the path.

    Parameters
    ----------
    path : str or os.PathLike
        Target file. Its folder must exist.
    data : str, bytes or any buffer
        Text (written as UTF-8) or raw bytes (not copied).
    durable : bool
        fsync the data before the rename (default). Only a cache whose entries carry
        their own checksum passes False: after a crash, an entry the rename made visible
        before its data reached the disk fails that checksum and is computed again.

    Raises
    ------
    OSError
        With ``filename`` set to ``path`` (not to the temporary file).
    """
    raw = data.encode("utf-8") if isinstance(data, str) else memoryview(data)
    return write_atomic_chunks(path, (raw,), durable)


def write_atomic_chunks(path, chunks, durable: bool = True) -> Path:
    """Write the concatenation of ``chunks`` (an iterable of bytes-like) to ``path`` atomically.

    As :func:`write_atomic`, for output made piece by piece: each chunk is written
    as it comes, so the whole file is never held in memory (also when an active
    :class:`calib.outputs.OutputSet` stages it). If producing a chunk raises, the target
    is left as it was.
    """
    path = Path(path)
    output_set = ACTIVE_SET.get()
    if output_set is not None and output_set.stage(path, chunks):
        return path                      # moved in with the rest of its set
    digest = new_digest() if ledger.WRITER.get() is not None else None   # a verb records
    tmp = write_beside(path, chunks, digest, durable)
    try:
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
    if digest is not None:
        ledger.record(path, digest.hexdigest(), digest.n_bytes)
    return path


class _Digest:
    """SHA-256 of what is written, with its length (``n_bytes``), for :mod:`calib.ledger`."""

    def __init__(self):
        self._h = hashlib.sha256()
        self.n_bytes = 0

    def update(self, chunk) -> None:
        self._h.update(chunk)

    def hexdigest(self) -> str:
        return self._h.hexdigest()


def new_digest() -> _Digest:
    """A digest for :func:`write_beside` whose result :func:`calib.ledger.record` takes."""
    return _Digest()


def save_figure(fig, path, dpi: int = 110) -> Path:
    """Write a matplotlib figure to ``path`` as PNG, atomically (:func:`write_atomic`).

    ``fig`` may be a ``matplotlib.figure.Figure`` made without pyplot (no global
    backend is selected); a pyplot figure works too and is left open.
    """
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return write_atomic(path, buf.getvalue())
