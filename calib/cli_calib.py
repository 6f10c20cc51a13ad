"""``linescan calibrate`` and ``linescan measure``: thin wrappers over the Python API.

Errors are raised as :class:`~calib.errors.LinescanError`; ``calib.cli`` turns
them into one line on stderr and exit status 2. Output files are written
atomically, and nothing is written when anything fails.
"""

from __future__ import annotations

import argparse
import sys

from .errors import InputError, MeasurementError
from .methods import names as method_names

# numpy, pandas and the fitting code are imported inside the commands: `linescan --help`
# must not pay for them.

CALIBRATE_EPILOG = """examples:
  linescan calibrate obs.csv --out model.json
  linescan calibrate obs.csv --out model.json --method ma2014
  linescan calibrate obs.csv --out model.json --sigma-px 0.43
  linescan calibrate obs.csv --out model.json --correct-bias --rig scenes/default.toml
  linescan calibrate obs.csv --out m.json --correct-bias --rig render/rig.json --method ma2014
  linescan calibrate obs.csv --out m.json --correct-bias --rig r.toml --targets targets.csv
  linescan calibrate obs.csv --out m.json --parametrisation u0_prior:20
  linescan calibrate obs.csv --out m.json --estimate-placement
  linescan calibrate obs.csv --out m.json --estimate-placement --placement-sigma-mm 0.3

OBS.csv has a header line and the columns camera (1 or 2), X_w, Y_w (mm) and
u (px, as observed; pixel i is centred at u = i), plus optional translation, rod.
See docs/conventions.md.
"""

MEASURE_EPILOG = """examples:
  linescan measure model.json pairs.csv --out points.csv
  linescan measure model.json pairs.csv --out points.csv --sigma-px 0.3 --invalid nan
  linescan measure model.json pairs.csv --out points.csv --correct-bias
  linescan measure model.json pairs.parquet --out points.parquet

PAIRS.csv has columns u1, u2 (px); other columns are copied to POINTS.csv, which
adds X_w, Y_w (mm) and their 1-sigma sigma_X, sigma_Y (mm) from the calibration's
covariance plus pixel noise sigma_px on the pairs (default: the calibration's).
outside_field is 1 for a pair measured more than 10 % of the calibrated field's size
beyond it (the calibration points' box, kept in the model; the lens is extrapolated
there). With --correct-bias, bias_unpredicted is 1 where the rod model could not predict
the bias (left uncorrected; counted on stderr). A .parquet (or .pq) name is read or
written as Parquet, anything else as CSV (calib/pairs_io.py).
"""


def cmd_calibrate(args) -> int:
    from .cli import refuse_overwrite
    from .modelfile import save_model
    from .observations import read_observations_csv, validate_observations
    from .parametrisation import parse
    from .stereo import calibrate
    from .stereo_model import bias_correction_line
    par = parse(args.parametrisation)        # a bad name fails before the CSV is read
    placement_options(args)                  # so does a bad --placement-sigma-mm
    inputs = [("observations file", args.obs)]
    inputs += [(f"--{k} file", v) for k in ("rig", "targets") if (v := getattr(args, k, None))]
    refuse_overwrite([("--out", args.out)], inputs)
    df = read_observations_csv(args.obs)
    validate_observations(df, source=str(args.obs))  # CSV line numbers in messages
    bias_kw = bias_options(args)
    print_bias_notes(df, bias_kw, str(args.obs))
    model = calibrate(df, method=args.method, sigma_px=args.sigma_px, parametrisation=par,
                      **bias_kw, **placement_options(args))
    save_model(model, args.out)
    print(model.summary())
    block = model.fit_info.get("bias_correction")
    if block is not None and not block["converged"]:
        print(f"warning: {bias_correction_line(block)}; the model is kept, but its bias "
              "correction is not self-consistent", file=sys.stderr)
    from .identifiability import identifiability_report
    print(identifiability_report(model, df).text())
    print(f"wrote {args.out}")
    return 0


def cmd_measure(args) -> int:
    import numpy as np

    from .cli import refuse_overwrite
    from .modelfile import load_model
    from .pairs_io import read_pairs, write_points
    refuse_overwrite([("--out", args.out)], [("model file", args.model),
                                             ("pairs file", args.pairs)])
    model = load_model(args.model)
    pairs = read_pairs(args.pairs)                 # CSV or Parquet; checked (calib.pairs_io)
    correct = getattr(args, "correct_bias", False)
    outputs = (("X_w", "Y_w", "sigma_X", "sigma_Y", "outside_field")
               + (("bias_unpredicted",) if correct else ()))
    clash = [c for c in outputs if c in pairs.table.column_names]
    if clash:
        raise InputError(f"{args.pairs}: already has output column(s) {', '.join(clash)}; "
                         "rename them first")
    u1, u2 = pairs.u1, pairs.u2
    on_invalid = args.invalid
    new = {}
    try:
        if correct:
            from .bias_correction import measure_corrected
            X, Y, _, unpredicted = measure_corrected(model, u1, u2, on_invalid=on_invalid,
                                                     return_unpredicted=True)
        else:
            X, Y = model.measure(u1, u2, on_invalid=on_invalid)
    except MeasurementError as exc:       # name the file and its 1-based line, not "pair i"
        if not isinstance(exc.index, int):
            raise
        detail = str(exc).removeprefix(f"pair {exc.index}: ").replace("on_invalid='nan'",
                                                                      "--invalid nan")
        raise MeasurementError(f"{args.pairs} {pairs.where(exc.index)}: {detail}",
                               index=exc.index) from None
    new["X_w"], new["Y_w"] = X, Y
    if model.covariance[0] is not None:
        new["sigma_X"], new["sigma_Y"] = _sigma_xy(model, u1, u2, X, Y, args.sigma_px,
                                                   reuse_points=not correct)
    else:
        print(f"note: model {args.model} ({model.method}) has no parameter covariance; "
              "sigma_X, sigma_Y not written", file=sys.stderr)
    field = model.fit_info.get("field_mm")
    if field is not None:                      # models from before it: not checked
        from .calibrated_field import describe, outside
        from .defaults import FIELD_MARGIN
        far = outside(field, X, Y)
        new["outside_field"] = far.astype(np.int8)
        if far.any():
            print(f"note: {int(far.sum())} of {len(u1)} pairs lie far outside the calibrated "
                  f"field ({describe(field)}; more than {FIELD_MARGIN:.0%} of its size "
                  "beyond it): the lens model is extrapolated there; flagged in column "
                  "outside_field", file=sys.stderr)
    if correct:
        new["bias_unpredicted"] = unpredicted.astype(np.int8)
        n_un = int(unpredicted.sum())
        if n_un:
            print(f"note: {n_un} of {len(u1)} pairs: bias not predictable (the rod model "
                  "finds no spot there), left uncorrected; flagged in column "
                  "bias_unpredicted", file=sys.stderr)
    write_points(args.out, pairs, new)
    n_bad = int((~np.isfinite(X)).sum())
    print(f"measured {len(X)} pairs ({n_bad} invalid, NaN)" if n_bad
          else f"measured {len(X)} pairs", f"-> {args.out}")
    return 0


#: Pairs per block of the uncertainty (bounds its (N, 8) Jacobians' memory).
SIGMA_BLOCK = 1 << 14


def _sigma_xy(model, u1, u2, X, Y, sigma_px, reuse_points: bool):
    """1-sigma of the measured points, block by block; NaN where X, Y are not finite.

    ``reuse_points``: X, Y are the model's own measurement of the pairs, so the
    uncertainty does not triangulate them again (with --correct-bias they are the
    corrected points, and the uncertainty measures the pairs itself, as before)."""
    import numpy as np

    ok = np.flatnonzero(np.isfinite(X) & np.isfinite(Y))
    sX, sY = np.full(X.shape, np.nan), np.full(X.shape, np.nan)
    for i in range(0, ok.size, SIGMA_BLOCK):
        j = ok[i:i + SIGMA_BLOCK]
        pts = (X[j], Y[j]) if reuse_points else None
        sX[j], sY[j] = model.uncertainty(u1[j], u2[j], sigma_px=sigma_px, points_mm=pts)
    return sX, sY


def add_placement_options(p) -> None:
    """``--estimate-placement``, ``--placement-sigma-mm`` and ``--rod-sigma-mm``."""
    p.add_argument("--estimate-placement", action="store_true",
                   help="fit each translation's offset and rotation with both cameras "
                        "instead of trusting the map (method wang2022p; needs a translation "
                        "column; docs/method.md, 'Estimating the placement')")
    p.add_argument("--placement-sigma-mm", metavar="S", default=None,
                   help="the map's placement tolerance, mm: prior sigma of each offset per "
                        "axis (rotation: S over the target's half-length), or 'auto': "
                        "estimated from the data (REML; docs/method.md). Default auto")
    p.add_argument("--rod-sigma-mm", metavar="S", default=None,
                   help="also fit each rod's offset on the target, with this prior sigma "
                        "(the target's precision), mm")


def placement_options(args) -> dict:
    """The keyword arguments of ``--estimate-placement`` for ``calibrate`` and
    ``crossval``, checked before any work (InputError naming the option)."""
    from .methods import resolve
    from .placement_prior import check_sigma_mm, check_sigma_or_auto
    est = getattr(args, "estimate_placement", False)
    S, rod = getattr(args, "placement_sigma_mm", None), getattr(args, "rod_sigma_mm", None)
    entry = resolve(args.method, est)
    if entry.placement_of is None:
        if S is not None or rod is not None:
            raise InputError("--placement-sigma-mm and --rod-sigma-mm are only used with "
                             "--estimate-placement")
        return {}
    return {"estimate_placement": True,
            "placement_sigma_mm": None if S is None else check_sigma_or_auto(
                S, "--placement-sigma-mm"),
            "rod_sigma_mm": None if rod is None else check_sigma_mm(rod, "--rod-sigma-mm")}


def add_bias_options(p, what: str) -> None:
    """``--correct-bias``, ``--rig`` and ``--targets``: what the bias correction needs."""
    p.add_argument("--correct-bias", action="store_true",
                   help=f"{what}; needs --rig. Without a translation column every "
                        "observation is corrected as a rod standing alone")
    p.add_argument("--rig", metavar="RIG", default=None,
                   help="lasers, rod diameter, PSF: a rig TOML over scenes/default.toml, read "
                        "as `render` reads it, or a render folder (or its rig.json)")
    p.add_argument("--targets", metavar="TARGETS.csv", default=None,
                   help="every rod of each placement (translation, rod, X_w, Y_w), so rods "
                        "left out of OBS.csv still shade the others; refused if a rod of "
                        "OBS.csv stands elsewhere in it")


def bias_options(args) -> dict:
    """The keyword arguments of ``--correct-bias`` for ``calibrate`` and ``crossval``,
    checked before any fit; the rig is read as ``render`` reads it (:mod:`calib.rig`)."""
    rig, targets = getattr(args, "rig", None), getattr(args, "targets", None)
    if not getattr(args, "correct_bias", False):
        if rig or targets:
            raise InputError("--rig and --targets are only used with --correct-bias")
        return {}
    from .detect_dir import read_targets
    from .lasers import read_illumination
    if not rig:
        raise InputError("--correct-bias needs the lasers: give --rig RIG (a rig TOML or a "
                         "render folder's rig.json)")
    return {"correct_bias": True, "rig": read_illumination(rig),
            "targets": read_targets(targets) if targets else None}


def print_bias_notes(df, bias_kw: dict, source: str) -> None:
    """Say on stderr how ``--correct-bias`` treats observations without translation/rod,
    and refuse ``--targets`` that disagree with them (before any fit)."""
    if not bias_kw.get("correct_bias"):
        return
    from .observations import check_targets, standing_alone_note
    if bias_kw.get("targets") is not None:
        check_targets(df, bias_kw["targets"], source="--targets")
    note = standing_alone_note(df)
    if note:
        print(f"note: {source}: {note}", file=sys.stderr)


def add_parsers(subparsers) -> None:
    """Register ``calibrate`` and ``measure`` with the ``linescan`` parser."""
    fmt = argparse.RawDescriptionHelpFormatter
    p = subparsers.add_parser(
        "calibrate", help="calibrate a stereo rig from target observations (Eq. 10-15)",
        description="Calibrate both cameras from OBS.csv and write a model file; prints a "
                    "summary like Table 1 of Wang et al. (2022) with 1-sigma.",
        epilog=CALIBRATE_EPILOG, formatter_class=fmt)
    p.add_argument("obs", metavar="OBS.csv", help="observations table")
    p.add_argument("--out", metavar="MODEL.json", required=True, help="model file to write")
    p.add_argument("--method", choices=method_names(), default="wang2022",
                   help="calibration method (default: wang2022)")
    p.add_argument("--sigma-px", type=float, default=None, metavar="S",
                   help="known pixel noise for the covariance (default: from the residuals)")
    add_bias_options(p, "remove the detection bias of thick rods (calib.bias_correction; "
                        "docs/method.md)")
    add_placement_options(p)
    p.add_argument("--parametrisation", metavar="NAME", default="eq14",
                   help="wang2022's unknowns: eq14 (default, the paper's), fix_k0 (k0 = 0), "
                        "u0_prior[:SIGMA_PX] (u0 ~ N(sensor centre, SIGMA^2), default 20 px), "
                        "centre (projection centre instead of tx, tz); "
                        "calib/parametrisation.py, docs/method.md")
    p.set_defaults(func=cmd_calibrate)

    m = subparsers.add_parser(
        "measure", help="measure (X_w, Y_w) of pixel pairs with a model (Eq. 16)",
        description="Triangulate the pixel pairs u1, u2 of PAIRS.csv with MODEL.json.",
        epilog=MEASURE_EPILOG, formatter_class=fmt)
    m.add_argument("model", metavar="MODEL.json", help="model file from 'linescan calibrate'")
    m.add_argument("pairs", metavar="PAIRS.csv", help="table with columns u1, u2 (px)")
    m.add_argument("--out", metavar="POINTS.csv", required=True, help="table to write")
    m.add_argument("--sigma-px", type=float, default=None, metavar="S",
                   help="pixel noise of the pairs (default: the calibration's sigma_px)")
    m.add_argument("--invalid", choices=("raise", "nan"), default="raise",
                   help="invalid pairs (NaN, off the sensor, parallel rays): error (default) "
                        "or NaN in the output")
    m.add_argument("--correct-bias", action="store_true",
                   help="remove each rod's detection bias with the lasers stored in MODEL.json "
                        "(a model from 'linescan calibrate --correct-bias')")
    m.set_defaults(func=cmd_measure)
