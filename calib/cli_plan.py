"""``linescan plan``: a thin layer over :mod:`calib.plan`.

Errors are :class:`~calib.errors.LinescanError` (one line, exit 2 via ``calib.cli``);
everything is computed before the first file is written, each file atomically.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
from pathlib import Path

from .defaults import DEFAULT_SIGMA_PX, PLAN_BIAS_BOUND_PX, PLAN_GAP_PX
from .fileio import write_atomic
from .limits import bound_help, bounded_int, real_in

EPILOG = """examples:
  linescan plan --out PLAN.toml
  linescan plan --rig my_rig.toml --translations 9 --out PLAN.toml
  linescan plan --rig my_rig.toml --score
  linescan plan --rig my_rig.toml --score --out SCORE.toml
  linescan plan --rig my_rig.toml --reference my_current_layout.toml --out PLAN.toml

PLAN.toml holds a [target] table with placement = [[x0_mm, y0_mm], ...] (rod 0 of
each translation) that a rig file takes as it is. Beside it: PLAN.png (layout over
the field with the predicted sigma map, rods as each camera sees them),
PLAN_compare.csv (planned vs the reference) and PLAN_rods.csv (constraints per rod).
The plan is held to the reference (default: the zigzag): the search is penalised for
any predicted figure (mean and worst error in X and Y, corrected and uncorrected) in
which it would be worse; the last line says whether it is.
"""


def plan_toml(result, rig, constraints: str = "") -> str:
    """The placement block for a rig file; ``constraints`` names what it was planned under."""
    s = result.score.summary()
    pairs = ",\n    ".join(f"[{x:.1f}, {y:.1f}]" for x, y in result.placement)
    return (f"# linescan plan: {len(result.placement)} translations of {rig.rods} rods. Predicted "
            f"over the field, mean / worst, mm:\n#   corrected (random part)  X "
            f"{s['mean_sigma_X_mm']:.3g} / {s['max_sigma_X_mm']:.3g}, Y "
            f"{s['mean_sigma_Y_mm']:.3g} / {s['max_sigma_Y_mm']:.3g}\n"
            f"#   uncorrected (+ bias)     X {s['mean_error_X_mm']:.3g} / "
            f"{s['max_error_X_mm']:.3g}, Y {s['mean_error_Y_mm']:.3g} / "
            f"{s['max_error_Y_mm']:.3g}\n"
            f"#   max shadow bias {s['max_abs_shadow_px']:.3g} px; {verdict(result)}\n"
            + (f"# planned with {constraints}\n" if constraints else "") +
            f"[target]\ntranslations = {len(result.placement)}\n"
            f"placement = [\n    {pairs},\n]  # rod 0's [X_w, Y_w] per translation, mm\n")


def verdict(result) -> str:
    """One sentence: is the layout worse than the reference in any predicted figure?"""
    worse = result.worse_than_reference()
    ratios = result.score.versus(result.reference.figures)
    if not worse:
        return f"no worse than the {result.reference_name} in any predicted figure"
    return (f"worse than the {result.reference_name} in "
            + ", ".join(f"{k} (x{ratios[k]:.3f})" for k in worse))


def plan_png(rig, scores, titles) -> bytes:
    """PNG: per layout, the σ map over the field, the rods, and each camera's view."""
    import numpy as np
    from matplotlib.figure import Figure  # no pyplot: no global backend switch

    from .model import project
    fig = Figure(figsize=(6 * len(scores), 9), layout="constrained")
    axes = fig.subplots(2, len(scores), squeeze=False)
    vmax = max(float(np.sqrt(0.5 * (sc.sigma.sigma_X**2 + sc.sigma.sigma_Y**2)).max())
               for sc in scores)
    for col, (sc, title) in enumerate(zip(scores, titles)):
        ax, bx = axes[0, col], axes[1, col]
        sg = sc.sigma
        nx = int(np.unique(sg.X_w).size)
        sP = np.sqrt(0.5 * (sg.sigma_X**2 + sg.sigma_Y**2)).to_numpy().reshape(-1, nx)
        im = ax.imshow(sP, origin="lower", cmap="magma_r", vmin=0, vmax=vmax, aspect="equal",
                       extent=[sg.X_w.min(), sg.X_w.max(), sg.Y_w.min(), sg.Y_w.max()])
        r = sc.rods
        ax.scatter(r.X_w, r.Y_w, c=np.where(r.ok, "tab:green", "tab:red"), s=12)
        fig.colorbar(im, ax=ax, label="predicted σ_P = √((σ_X²+σ_Y²)/2), mm")
        ax.set_title(f"{title}: mean σ_X {sg.sigma_X.mean():.3g}, worst {sg.sigma_X.max():.3g} mm; "
                     f"{int((~r.ok).sum())} rods violate", fontsize=9)
        ax.set_xlabel("X_w (mm)")
        ax.set_ylabel("Y_w (mm)")
        for k, cam in enumerate(rig.cameras):
            u = project(cam, r.X_w.to_numpy(), r.Y_w.to_numpy())
            bx.scatter(u, r.translation + 0.2 * k, s=8, c=np.where(r.ok, f"C{k}", "tab:red"),
                       label=f"camera {cam.id}")
        bx.set_xlim(-0.5, rig.cameras[0].width_px - 0.5)
        bx.set_xlabel("u (px)")
        bx.set_ylabel("translation")
        bx.set_title("rods as each camera sees them (red: violates a constraint)", fontsize=9)
        bx.legend(fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def _csv(df) -> str:
    buf = io.StringIO()
    df.to_csv(buf, index=False)
    return buf.getvalue()


def cmd_plan(args) -> int:
    from .errors import InputError
    from .outputs import refuse_overwrite
    from .plan import PlanResult, plan_layout, score_layout
    from .plan_rig import read_rig, rig_placement, zigzag_placement
    if args.out:                      # before the search: no output may be an input
        refuse_overwrite(plan_outputs(args.out),
                         [("--rig file", args.rig), ("--reference file",
                                                     None if args.reference == "zigzag"
                                                     else args.reference)])
    rig = read_rig(args.rig, translations=args.translations)
    if args.reference == "zigzag":
        ref, ref_name = "zigzag", "zigzag"
    else:
        ref, ref_name = _reference_placement(args.reference), Path(args.reference).stem
    kw = dict(sigma_px=args.sigma_px, gap_px=args.gap_px, bias_limit_px=args.bias_bound_px,
              bias_fn=None if args.no_bias else "model")
    if args.score:
        sc = score_layout(rig, rig_placement(rig), **kw)
        ref_sc = score_layout(rig, zigzag_placement(rig) if isinstance(ref, str) else ref, **kw)
        res = PlanResult(placement=sc.placement, score=sc, reference=ref_sc,
                         reference_name=ref_name, held=False, nfev=0)
        print(sc.rods.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
        print(", ".join(f"{k} = {v:.4g}" for k, v in sc.summary().items()))
        print(f"the rig's placement: {verdict(res)}")
        if args.out:
            _write(args.out, rig, res, [sc, ref_sc], ["rig's placement", ref_name],
                   _constraints(args), name="rig")
        return 0
    if not args.out:
        raise InputError("--out PLAN.toml is needed (or --score)")
    res = plan_layout(rig, seed=args.seed, starts=args.starts, maxiter=args.maxiter, reference=ref,
                      hold=not args.no_hold, **kw)
    res = dataclasses.replace(res, reference_name=ref_name)
    print(res.comparison().to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"the plan: {verdict(res)}")
    _write(args.out, rig, res, [res.score, res.reference], ["planned", ref_name],
           _constraints(args))
    return 0


def _reference_placement(path):
    """The ``[target] placement`` list of the rig TOML ``path`` (InputError without one)."""
    from .errors import InputError, RigError
    from .plan_rig import read_rig, rig_placement
    from .rig_toml import read_rig_source
    try:
        target = read_rig_source(path).get("target", {})
    except RigError as exc:
        raise InputError(f"--reference {path}: {exc}") from None
    if not isinstance(target, dict) or "placement" not in target:
        raise InputError(f"--reference {path}: no [target] placement")
    return rig_placement(read_rig(path))


def _constraints(args) -> str:
    bias = "no bias" if args.no_bias else f"--bias-bound-px {args.bias_bound_px:g}"
    ref = f"--reference {args.reference}" + (" --no-hold" if args.no_hold else "")
    return (f"--gap-px {args.gap_px:g}, {bias}, --sigma-px {args.sigma_px:g}, {ref}, "
            f"--seed {args.seed} --starts {args.starts} --maxiter {args.maxiter} (linescan plan)")


def plan_outputs(out) -> list[tuple[str, Path]]:
    """``(what, path)`` of the files ``plan --out OUT`` writes: the TOML and its side files."""
    out = Path(out)
    stem = out.with_suffix("")
    return [("--out", out), ("--out's figure", Path(f"{stem}.png")),
            ("--out's comparison", Path(f"{stem}_compare.csv")),
            ("--out's rod table", Path(f"{stem}_rods.csv"))]


def _write(out, rig, res, scores, titles, constraints="", name="planned"):
    from .outputs import OutputSet
    paths = [p for _, p in plan_outputs(out)]
    data = [plan_toml(res, rig, constraints), plan_png(rig, scores, titles),
            _csv(res.comparison(name)), _csv(res.score.rods)]
    paths[0].parent.mkdir(parents=True, exist_ok=True)
    with OutputSet(*paths):               # the four files as one set
        for path, text in zip(paths, data):
            write_atomic(path, text)
    print("wrote " + ", ".join(str(p) for p in paths))




def add_parsers(subparsers) -> None:
    """Register ``plan`` with the ``linescan`` parser."""
    p = subparsers.add_parser(
        "plan", help="plan the target placements (or score a rig's own)",
        description="Propose n placements of the target that minimise the predicted "
                    "measurement error (random part and detection bias) under the per-rod "
                    "constraints, no worse than a reference layout, or score a layout.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rig", metavar="RIG", default=None,
                   help="rig TOML over scenes/default.toml, read as `render` reads it, or a "
                        "render folder (default: the default rig)")
    p.add_argument("--translations", type=bounded_int("translations"), default=None, metavar="N",
                   help="number of translations (default: the rig's; "
                        f"{bound_help('translations')})")
    p.add_argument("--out", metavar="PLAN.toml", default=None, help="placement block to write")
    p.add_argument("--score", action="store_true", help="score the rig's own placement")
    p.add_argument("--gap-px", type=real_in(0.0, None), default=PLAN_GAP_PX, metavar="G",
                   help=f"least distance between two rods' images, px (default {PLAN_GAP_PX:g})")
    p.add_argument("--bias-bound-px", type=real_in(0.0, None, lo_open=True),
                   default=PLAN_BIAS_BOUND_PX, metavar="B",
                   help="largest predicted lit-arc shadow bias per rod, px (default "
                        f"{PLAN_BIAS_BOUND_PX:g}: twice the 0.05 px Monte Carlo floor of a "
                        "detected centre at 256 spp)")
    p.add_argument("--no-bias", action="store_true",
                   help="count no bias (gap and occlusion constraints only)")
    p.add_argument("--sigma-px", type=real_in(0.0, None, lo_open=True), default=DEFAULT_SIGMA_PX,
                   metavar="S", help="pixel noise of the calibration observations, px (default "
                                     f"{DEFAULT_SIGMA_PX:g})")
    p.add_argument("--reference", default="zigzag", metavar="REF",
                   help="layout to compare with and hold the plan to: 'zigzag' (default) or a "
                        "rig TOML whose placement is taken")
    p.add_argument("--no-hold", action="store_true",
                   help="compare with the reference only; do not hold the search to it")
    p.add_argument("--seed", type=bounded_int("seed"), default=0,
                   help="seed of the search, an integer >= 0 (default 0)")
    p.add_argument("--starts", type=bounded_int("starts"), default=2, metavar="K",
                   help="independent searches, the best kept (default 2; run one per core; "
                        f"{bound_help('starts')})")
    p.add_argument("--maxiter", type=bounded_int("maxiter"), default=500, metavar="G",
                   help="generations of each differential evolution (default 500: ~20 s for "
                        f"7 translations of 8 rods on 2 cores; {bound_help('maxiter')})")
    p.set_defaults(func=cmd_plan)
