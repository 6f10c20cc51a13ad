"""Command-line machinery shared by every ``linescan`` verb: parser, dispatch, errors.

SYNOPSIS::

    from calib import cli
    parser = cli.build_parser(("calib.cli_calib", "calib.cli_detect"))
    sys.exit(cli.run(parser, sys.argv[1:]))

Each verb module lives beside the code it drives and defines
``add_parsers(subparsers)``; its top level imports only argparse and the
project's light modules (numpy, pandas, scipy, Mitsuba are imported inside the
command), so that ``linescan --help`` stays fast. This module knows only the
calibration package's verbs; the ``linescan`` entry point, which knows every
package, is :mod:`experiments.cli_main`. A verb module that fails to import is
an error (:class:`VerbLoadError`), never a verb silently missing.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import traceback
import warnings
from importlib import import_module
from pathlib import Path

from .errors import LinescanError
from .outputs import refuse_overwrite, same_file  # noqa: F401 - the verbs' rule

#: The calibration package's verb modules (each defines ``add_parsers``).
CALIB_VERB_MODULES = ("calib.cli_calib", "calib.cli_detect", "calib.cli_crossval",
                      "calib.cli_plan")

EPILOG = """examples:
  linescan calibrate obs.csv --out model.json
  linescan measure model.json pairs.csv --out points.csv
  linescan render --translations 7 --out out/render
  linescan detect out/render --out obs.csv
  linescan crossval obs.csv --out out/crossval
  linescan plan --translations 7 --out plan.toml
  linescan reproduce
"""


class VerbLoadError(RuntimeError):
    """A verb module could not be imported or registered: the installation is broken."""


class Parser(argparse.ArgumentParser):
    """argparse with usage errors on one line and exit status 2 (argparse's convention)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(verb_modules=CALIB_VERB_MODULES, *, description=None,
                 epilog=EPILOG) -> argparse.ArgumentParser:
    """The ``linescan`` parser with the verbs of ``verb_modules`` (module names, in order).

    Raises
    ------
    VerbLoadError
        A module cannot be imported or its ``add_parsers`` fails.
    """
    parser = Parser(prog="linescan",
                    description=description or "linescan command line: a thin layer over the "
                    "Python API.", epilog=epilog,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for name in verb_modules:
        try:
            import_module(name).add_parsers(sub)
        except Exception as exc:     # a broken verb is loud, not silently dropped
            raise VerbLoadError(f"cannot load the commands of {name}: "
                                f"{type(exc).__name__}: {exc}") from exc
    return parser


def run(parser: argparse.ArgumentParser, argv=None) -> int:
    """Parse ``argv``, run the verb; return the exit status.

    The project's errors and usage errors become one line on stderr and status 2
    (``--help`` still exits through ``SystemExit(0)``, as argparse does).
    """
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:          # usage error: already printed on one line
        if exc.code in (0, None):
            raise
        return exc.code if isinstance(exc.code, int) else 2
    from .numba_cache import ensure_numba_cache  # before any kernel is compiled
    note = ensure_numba_cache()
    if note:
        print(f"linescan {args.command}: {note}", file=sys.stderr)
    from . import ledger
    interrupts = []
    try:
        with _one_line_warnings(args.command), ledger.writing_as(f"linescan {args.command}"), \
                _counting_interrupts(interrupts):
            rc = args.func(args)
    except BrokenPipeError:            # the reader went away (``linescan … | head``)
        _silence_stdout()
        return 141                     # 128 + SIGPIPE, as a shell reports it
    except (KeyboardInterrupt, Exception) as exc:
        # an interrupt, or what one turned into (an import it cut short: ImportError)
        if isinstance(exc, KeyboardInterrupt) or interrupts:
            print(f"linescan {args.command}: interrupted", file=sys.stderr)
            return 130
        if isinstance(exc, LinescanError):
            print(f"linescan {args.command}: error: {exc}", file=sys.stderr)
            return 2
        if isinstance(exc, OSError):   # unreadable or missing files named on the command line
            print(f"linescan {args.command}: error: {exc.strerror or exc}: {exc.filename}",
                  file=sys.stderr)
            return 2
        if os.environ.get("LINESCAN_DEBUG"):   # a bug, not bad input: one line, the
            raise                              # traceback on request
        where = traceback.extract_tb(exc.__traceback__)[-1]
        print(f"linescan {args.command}: internal error: {type(exc).__name__}: {exc} (at "
              f"{Path(where.filename).name}:{where.lineno}; a bug, please report it; "
              "LINESCAN_DEBUG=1 prints the traceback; what was written is kept)",
              file=sys.stderr)
        return 1
    return int(rc or 0)


@contextlib.contextmanager
def _counting_interrupts(interrupts: list):
    """SIGINT appends to ``interrupts``, then raises KeyboardInterrupt as Python's own
    handler does. Only where SIGINT has Python's default handler (a process that ignores
    SIGINT keeps ignoring it).

    An interrupt can surface as another exception: one that cuts a C extension's import
    short becomes ``ImportError: initialization failed``; :func:`run` reports such an
    exception as the interrupt it was. (One raised inside a ctypes callback, llvmlite's
    while numba writes its cache, is "ignored" by Python: printed, and the verb goes on.
    Raising it again from a timer thread crashed the process in 2 of ~100 tries (SIGSEGV,
    the mechanism not isolated), so it is left so: a second Ctrl-C ends the verb.)"""
    if (signal.getsignal(signal.SIGINT) is not signal.default_int_handler
            or threading.current_thread() is not threading.main_thread()):
        yield
        return

    def on_sigint(signum, frame):
        interrupts.append(signum)
        signal.default_int_handler(signum, frame)

    signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


@contextlib.contextmanager
def _one_line_warnings(command: str):
    """Warnings during a verb (a corrupt or foreign sweep part, a cache entry recomputed)
    as one line on stderr, ``linescan VERB: warning: …``, not Python's two-line form."""
    def show(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        print(f"linescan {command}: warning: {text}", file=sys.stderr)
    with warnings.catch_warnings():
        warnings.showwarning = show
        yield


def _silence_stdout() -> None:
    # the interpreter would otherwise report the failed flush of stdout at exit
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv=None, verb_modules=CALIB_VERB_MODULES) -> int:
    """Run a ``linescan`` command line made of ``verb_modules`` (default: calib's verbs)."""
    try:
        parser = build_parser(verb_modules)
    except VerbLoadError as exc:
        print(f"linescan: internal error: {exc}", file=sys.stderr)
        return 1
    return run(parser, argv)


if __name__ == "__main__":
    sys.exit(main())
