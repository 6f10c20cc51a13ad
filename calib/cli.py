"""``linescan`` command line: a thin layer over the Python API.

Each sub-command lives beside the code it drives and registers itself with
``add_parsers(subparsers)``; this module only dispatches and turns the
project's errors into one-line messages with exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from importlib import import_module

from .errors import LinescanError

#: Modules that contribute sub-commands (each defines ``add_parsers``).
_COMMAND_MODULES = ("calib.cli_calib", "calib.cli_detect", "calib.cli_crossval",
                    "calib.cli_plan", "sim.cli", "experiments.cli")

EPILOG = """examples:
  linescan calibrate obs.csv --out model.json
  linescan measure model.json pairs.csv --out points.csv
  linescan render --translations 7 --out out/render
  linescan detect out/render --out obs.csv
  linescan reproduce
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # usage errors: one line, exit 2 (argparse's own convention)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="linescan", description=__doc__.splitlines()[0], epilog=EPILOG,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in _COMMAND_MODULES:
        try:
            mod = import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        mod.add_parsers(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc = args.func(args)
    except LinescanError as exc:
        print(f"linescan {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # unreadable or missing files named on the command line
        print(f"linescan {args.command}: error: {exc.strerror or exc}: {exc.filename}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"linescan {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
