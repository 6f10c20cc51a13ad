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
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["write_atomic", "write_atomic_chunks", "save_figure", "umask_mode"]


def umask_mode(base: int = 0o666) -> int:
    """``base`` less the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return base & ~mask


def write_atomic(path, data: str | bytes) -> Path:
    """Write ``data`` to ``path`` atomically; return the path.

    Parameters
    ----------
    path : str or os.PathLike
        Target file. Its folder must exist.
    data : str or bytes-like
        Text (written as UTF-8) or raw bytes (``bytes``, ``memoryview``, any buffer:
        written without a copy).

    Raises
    ------
    OSError
        With ``filename`` set to ``path`` (not to the temporary file).
    """
    raw = data.encode("utf-8") if isinstance(data, str) else memoryview(data)
    return write_atomic_chunks(path, (raw,))


def write_atomic_chunks(path, chunks) -> Path:
    """Write the concatenation of ``chunks`` (an iterable of bytes-like) to ``path`` atomically.

    As :func:`write_atomic`, for output made piece by piece: each chunk is written
    as it comes, so the whole file is never held in memory. If producing a chunk
    raises, the target is left as it was.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            for chunk in chunks:
                fh.write(chunk)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, umask_mode())          # mkstemp makes 0600; a plain open() would not
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
    return path


def save_figure(fig, path, dpi: int = 110) -> Path:
    """Write a matplotlib figure to ``path`` as PNG, atomically (:func:`write_atomic`).

    ``fig`` may be a ``matplotlib.figure.Figure`` made without pyplot (no global
    backend is selected); a pyplot figure works too and is left open.
    """
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return write_atomic(path, buf.getvalue())
