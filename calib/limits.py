"""Upper bounds of the command line's size arguments, each with its reason.

SYNOPSIS::

    from calib.limits import LIMITS, bounded_int, real_in
    p.add_argument("--starts", type=bounded_int("starts"), help=f"... {LIMITS['starts'].why}")
    p.add_argument("--gap-px", type=real_in(0.0, None))

Every size argument of every verb has an upper bound, so that a typo (an extra digit or
three) is refused at once instead of running for hours or taking the machine's memory.
Each bound is one line here: its value and the cost that sets it (timings: the plan's
``--maxiter`` help, 20 s for 7 translations on 2 cores; the render's 13 ms per line at
256 spp, ``scenes/default.toml``); ``--help`` prints the reason. A bound well above
any useful setting is the aim; a study that needs more calls the Python API, which has
no such bounds.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Limit:
    lo: int
    hi: int
    why: str


#: Bounds of the size arguments, by name (the option without its dashes).
LIMITS = {
    "starts": Limit(1, 64, "each start is one search of ~20 s per core at the default "
                           "--maxiter; 64 starts ~ 11 min on 2 cores"),
    "maxiter": Limit(1, 5000, "~0.04 s per generation for 7 translations; 5000 ~ 3.5 min "
                              "per start"),
    "translations": Limit(1, 100, "the paper uses 7; the plan searches 2 variables per "
                                  "translation and a render writes 2 images per translation"),
    "grid": Limit(2, 201, "points compared per axis; the cost grows with NX x NY, 201 x 201 "
                          "~ 400 times the default 11 x 9"),
    "folds": Limit(2, 100, "one calibration per fold, each needing its own translations"),
    "trials": Limit(1, 10000, "each trial renders or simulates and calibrates its own data "
                              "set; 10000 is 1000 times reproduce's default 10"),
    "spp": Limit(1, 16384, "render time grows with spp: ~13 ms per line at 256 spp, so "
                           "16384 ~ 0.8 s per line"),
    "workers": Limit(0, 256, "processes; more than the cores only adds memory and "
                             "start-up time"),
    "seed": Limit(0, 2**63 - 1, "a numpy SeedSequence entropy: an integer >= 0"),
}


def bounded_int(name: str):
    """An argparse ``type``: an integer within ``LIMITS[name]`` (else a one-line usage error)."""
    lim = LIMITS[name]

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lim.lo:
            raise argparse.ArgumentTypeError(f"must be >= {lim.lo}, got {v}")
        if v > lim.hi:
            raise argparse.ArgumentTypeError(f"must be <= {lim.hi} ({lim.why}), got {v}")
        return v
    parse.__name__ = f"integer in {lim.lo}..{lim.hi}"   # argparse names the type in its message
    return parse


def bound_help(name: str) -> str:
    """The bound of ``LIMITS[name]`` and its reason, for ``--help``."""
    lim = LIMITS[name]
    return f"at most {lim.hi}: {lim.why}"


def real_in(lo: float | None, hi: float | None, *, lo_open: bool = False):
    """An argparse ``type``: a finite number within ``lo`` .. ``hi`` (``lo_open``: > lo)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '>='} {lo:g}, "
                                             f"got {v:g}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi:g}, got {v:g}")
        return v
    parse.__name__ = "number"
    return parse


__all__ = ["LIMITS", "Limit", "bound_help", "bounded_int", "real_in"]
