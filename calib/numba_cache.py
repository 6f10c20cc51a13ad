"""Where numba caches compiled kernels, chosen before the first kernel is compiled.

SYNOPSIS::

    from calib.numba_cache import ensure_numba_cache
    note = ensure_numba_cache()     # None, or the one-line notice of a fallback
    kernel(readonly(x_mm), ...)     # one compiled specialisation, writable input or not

The kernels of ``calib.refine`` and ``calib.triangulate`` are compiled with
``numba.njit(cache=True)``. Numba stores that cache in ``$NUMBA_CACHE_DIR`` when it is set
and writable, else in a ``__pycache__`` beside the source, else under the user's cache
folder (``$XDG_CACHE_HOME`` or ``~/.cache``, "numba"); with none of them writable it ends
in ``RuntimeError: cannot cache function``. :func:`ensure_numba_cache` tries them in that
order (by creating a file, as numba does) and, when none is writable, points
``NUMBA_CACHE_DIR`` at a folder of the system's temporary directory, or, when that fails
too, turns caching off (each process then compiles its kernels again, ~1 s each). Either
way it returns a one-line notice, which the command line prints. ``linescan`` calls it
before running a verb; the Python API's user may call it before importing ``calib``.

Numba compiles one specialisation per argument type, and an array's type includes whether
it is writable: the same kernel called with a writable array and with a read-only one (a
pandas column, ``np.broadcast_to``) compiles twice (``calib.triangulate``'s kernel: ~5 s of
CPU each on a fresh clone). The input arrays of the kernels are therefore passed through
:func:`readonly`, so that each kernel compiles once.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

#: Source folders whose ``__pycache__`` holds the in-tree numba cache.
SOURCE_DIRS = (Path(__file__).resolve().parent,)


def writable(folder) -> bool:
    """True when a file can be created in ``folder`` (created first if need be)."""
    try:
        os.makedirs(folder, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return False
    return True


def user_cache_dir() -> Path:
    """Numba's user-wide cache folder on Linux (``appdirs.user_cache_dir("numba")``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "numba"


def readonly(a):
    """A read-only view of the ndarray ``a`` (any shape and dtype; no copy): what the
    kernels' input arrays are passed as, so that each compiles one specialisation."""
    v = a.view()
    v.flags.writeable = False
    return v


def disable_caching() -> None:
    """Make ``njit(cache=True)`` compile without caching: the dispatcher keeps numba's
    ``NullCache`` instead of looking for a cache folder."""
    from numba.core.dispatcher import Dispatcher
    Dispatcher.enable_caching = lambda self: None


def ensure_numba_cache() -> str | None:
    """Choose a writable numba cache (module docstring); the notice of a fallback, or None."""
    given = os.environ.get("NUMBA_CACHE_DIR")
    tried = ([Path(given)] if given else []) + [d / "__pycache__" for d in SOURCE_DIRS]
    tried.append(user_cache_dir())
    if any(writable(d) for d in tried):
        return None                          # numba finds a writable one itself
    where = ", ".join(str(d) for d in tried)
    fallback = os.path.join(tempfile.gettempdir(), f"linescan-numba-{os.getuid()}")
    if writable(fallback):
        os.environ["NUMBA_CACHE_DIR"] = fallback
        numba_config = sys.modules.get("numba.core.config")
        if numba_config is not None:         # numba read the environment at its import
            numba_config.CACHE_DIR = fallback
        return f"note: no writable folder for numba's cache ({where}); caching in {fallback}"
    disable_caching()
    return (f"note: no writable folder for numba's cache ({where}, {fallback}); running "
            "uncached (kernels compile again in every process)")


__all__ = ["SOURCE_DIRS", "disable_caching", "ensure_numba_cache", "readonly",
           "user_cache_dir", "writable"]
