"""``linescan budget RIG``: the accuracy a rig's tolerances predict (thin layer).

Calls :func:`experiments.error_budget_report.budget_rig`; the figures and their
definitions: :mod:`experiments.error_budget`.
"""

from __future__ import annotations

import argparse

from calib.limits import bound_help, bounded_int

EPILOG = """examples:
  linescan budget my_rig.toml --out out/budget        # budget.{md,csv,png}
  linescan budget my_rig.toml --trials 20 --workers 2 --out out/budget
  linescan budget my_rig.toml --rendered --out out/budget   # + rendered rows (minutes)
  linescan report experiments/error_budget.toml       # the typical tolerances, for reports/

The rig's [tolerances] give the 1σ of each as-built quantity (docs/rig.md). Printed: the
residual (Table 1) and Table 2's RMS against the truth and against the map with all of
them together; the files add each tolerance alone and its share of the error.
--rendered adds rows on rendered data for the sources that act through light (the rods'
own tilt, the plate's bow and twist, speckle when [optics] speckle is on), which analytic
data cannot stand in for: each rendered trial takes tens of seconds.
"""


def _budget(args) -> int:
    from pathlib import Path

    from calib.errors import InputError
    from calib.outputs import refuse_overwrite

    from . import error_budget_report as ebr

    if not (args.sigma_px >= 0):
        raise InputError(f"--sigma-px must be >= 0, got {args.sigma_px}")
    out = Path(args.out)
    refuse_overwrite([(f"--out {args.out}'s", out / f"budget.{e}") for e in ("md", "csv", "png")],
                     [] if args.rig is None else [("RIG", args.rig)])
    if not args.rendered and (args.rendered_trials is not None or args.spp is not None):
        raise InputError("--rendered-trials and --spp are only used with --rendered")
    from . import error_budget as eb
    rendered = None if not args.rendered else {
        "trials": 3 if args.rendered_trials is None else args.rendered_trials,
        "spp": eb.RENDERED_SPP if args.spp is None else args.spp}
    tab, paths, rend = ebr.budget_rig(args.rig, out, trials=args.trials, seed=args.seed,
                                      sigma_px=args.sigma_px, workers=args.workers,
                                      corrected=args.correct_bias, progress=not args.quiet,
                                      rendered=rendered)
    print("\n".join(ebr.summary_lines(tab, rend)))
    for p in paths:
        print(f"wrote {p}")
    return 0


def add_parsers(subparsers) -> None:
    """Register ``budget`` on the ``linescan`` parser."""
    b = subparsers.add_parser("budget", help="predict the accuracy of a rig from its tolerances",
                              description="Analytic Monte Carlo of a rig's [tolerances]: the "
                              "residual and Table 2's RMS against the truth and the map, each "
                              "tolerance alone and all together.", epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    b.add_argument("rig", nargs="?", default=None, help="rig TOML with a [tolerances] table")
    b.add_argument("--out", required=True, help="output folder (budget.md, .csv, .png)")
    b.add_argument("--trials", type=bounded_int("trials"), default=8,
                   help=f"trials per configuration (default: 8; {bound_help('trials')})")
    b.add_argument("--seed", type=bounded_int("seed"), default=14, help="seed (default: 14)")
    b.add_argument("--sigma-px", type=float, default=0.055,
                   help="pixel noise of the detected centres, px (default: 0.055, the rendered "
                        "rig's random part of detection)")
    b.add_argument("--workers", type=bounded_int("workers"), default=2,
                   help=f"processes (default: 2; {bound_help('workers')})")
    b.add_argument("--correct-bias", action="store_true",
                   help="also the arms corrected with the measured lasers and rod diameter")
    b.add_argument("--rendered", action="store_true",
                   help="also rendered rows for the sources that act through light (rod "
                        "tilt, plate bow and twist, speckle), both arms")
    b.add_argument("--rendered-trials", type=bounded_int("trials"), default=None,
                   help=f"rendered trials per configuration (default: 3; {bound_help('trials')})")
    b.add_argument("--spp", type=bounded_int("spp"), default=None,
                   help=f"samples per pixel of the rendered rows (default: 64; "
                        f"{bound_help('spp')})")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=_budget)
