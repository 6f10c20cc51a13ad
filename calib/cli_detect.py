"""``linescan detect``: rod centres in a directory of line images → observations CSV.

The algorithm is described in ``docs/detection.md``; the directory layout is that
of ``linescan render`` (``camK_tNN.png``, ``targets.csv``, optional ``rig.json``).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from .defaults import DEFAULT_ROD_DIAMETER_MM
from .errors import InputError, RigError
from .fileio import write_atomic

EXAMPLES = """examples:
  linescan detect out/render --out obs.csv
  linescan detect grabbed/ --orientation 1:-1,2:+1 --saturation-level 4095 --out obs.csv
  linescan detect out/render --detector min_separation_px=8,window_margin_px=3 --out obs.csv
"""


def parse_orientation(text: str) -> dict[int, int]:
    """``"1:+1,2:-1"`` → ``{1: 1, 2: -1}``."""
    out = {}
    for item in text.split(","):
        cam, sep, val = item.strip().partition(":")
        try:
            k, o = int(cam), int(val)
        except ValueError:
            k = o = None
        if not sep or k not in (1, 2) or o not in (1, -1):
            raise InputError(f"--orientation: expected CAM:±1 items like 1:+1,2:-1, got {item!r}")
        out[k] = o
    return out


#: Files of a detect directory that detect reads (besides its line images).
INPUT_NAMES = ("targets.csv", "rig.json", "manifest.json")
IMAGE_SUFFIXES = (".png", ".tif", ".tiff")


def detect_inputs(directory) -> list[tuple[str, Path]]:
    """``(what, path)`` of every file in ``directory`` that ``detect`` may read."""
    d = Path(directory)
    found = [(f"input {name}", d / name) for name in INPUT_NAMES if (d / name).exists()]
    if d.is_dir():
        found += [("input image", f) for f in sorted(d.iterdir())
                  if f.suffix.lower() in IMAGE_SUFFIXES]
    return found


def summarise(obs, report, max_lines: int = 20) -> str:
    """Short text summary: per camera images, rods kept, problems; then the problems."""
    lines = []
    cams = sorted(set(obs["camera"]) | set(report["camera"]))
    for k in cams:
        o = obs[obs["camera"] == k]
        r = report[report["camera"] == k]
        n_img = len(set(o["translation"]) | set(r["translation"]))
        counts = {p: int((r["problem"] == p).sum())
                  for p in ("missing", "saturated", "ambiguous", "extra", "unidentified")}
        lines.append(f"camera {k}: {n_img} image(s) with rods, {len(o)} rod centre(s) kept; "
                     + ", ".join(f"{v} {p}" for p, v in counts.items()))
    # every clipped rod is flagged; the other problems up to max_lines
    sat = report["problem"] == "saturated"
    shown = report[sat | (~sat).cumsum().le(max_lines) & ~sat]
    for row in shown.itertuples():
        rod = "" if row.rod < 0 else f" rod {row.rod}"
        lines.append(f"  {row.image}{rod}: {row.problem} ({row.detail})")
    if len(report) > len(shown):
        lines.append(f"  ... {len(report) - len(shown)} more problem(s); see --report")
    return "\n".join(lines)


def clip_level(args) -> tuple[float | None, str]:
    """The clipping level detect uses and the line that says where it comes from."""
    from .saturation import manifest_clip_level

    level = args.saturation_level
    if level is not None:
        if not (math.isfinite(level) and level > 0):
            raise InputError(f"--saturation-level {level:g}: the saturation level must be a "
                             "positive number of DN")
        return level, f"clipping level {level:g} DN (--saturation-level)"
    found = manifest_clip_level(args.dir)
    if found is None:
        return None, ("clipping level: the images' sample type (255 or 65535 DN): no "
                      "manifest.json; give --saturation-level for a sensor of fewer bits")
    return found[0], f"clipping level {found[0]:g} DN ({found[1]})"


def rod_diameter(args) -> float:
    """The rod diameter detect predicts occlusions with, mm: ``--rod-diameter-mm``; else,
    for a render folder (its ``manifest.json`` holds a rig), the rig as its user knows it,
    read by the one reader (:func:`calib.rig.load_rig`: the measured diameter); else
    :data:`calib.defaults.DEFAULT_ROD_DIAMETER_MM`."""
    if args.rod_diameter_mm is not None:
        return args.rod_diameter_mm
    from .rig import load_rig
    from .rig_toml import read_rig_source

    man = Path(args.dir) / "manifest.json"
    if not man.is_file():
        return DEFAULT_ROD_DIAMETER_MM
    try:
        read_rig_source(man)
    except RigError:                 # a manifest without a rig (not a render): the default
        return DEFAULT_ROD_DIAMETER_MM
    return load_rig(man).target.rod_diameter_mm


def run_detect(args) -> int:
    from .detect_dir import detect_directory
    from .detector_params import DEFAULT_DETECTOR, parse_detector_params
    from .outputs import OutputSet, refuse_overwrite

    out = Path(args.out)
    refuse_overwrite([("--out", out), ("--report", args.report)],   # a render's truth too
                     [*detect_inputs(args.dir), ("render folder", args.dir)])
    for opt, path in (("--out", out), ("--report", args.report)):
        if path is not None and not Path(path).parent.is_dir():
            raise InputError(f"{opt}: directory {Path(path).parent} does not exist")
    orientation = parse_orientation(args.orientation) if args.orientation else None
    params = parse_detector_params(args.detector) if args.detector else DEFAULT_DETECTOR
    level, level_line = clip_level(args) if Path(args.dir).is_dir() else (None, "")
    obs, report = detect_directory(args.dir, estimator=args.estimator, orientation=orientation,
                                   saturation_level=level,
                                   rod_diameter_mm=rod_diameter(args),
                                   keep_flagged=args.keep_flagged, params=params)
    if obs.empty:
        counts = report["problem"].value_counts()
        found = f" ({', '.join(f'{v} {k}' for k, v in counts.items())})" if len(counts) else ""
        raise InputError(f"{args.dir}: no rod centres detected{found}; nothing written")
    with OutputSet(out, args.report):
        write_atomic(out, obs.to_csv(index=False))
        if args.report:
            write_atomic(args.report, report.to_csv(index=False))
    print(level_line)
    print(summarise(obs, report))
    print(f"wrote {len(obs)} observation(s) to {out}")
    return 0


def add_parsers(subparsers) -> None:
    p = subparsers.add_parser(
        "detect", help="detect rod centres in line images and write observations",
        description=__doc__.splitlines()[0], epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dir", metavar="DIR", help="directory with camK_tNN.png and targets.csv")
    p.add_argument("--out", required=True, metavar="OBS.csv",
                   help="observations: camera, translation, rod, X_w, Y_w, u")
    p.add_argument("--estimator", choices=("centroid", "gaussian", "parabola"),
                   default="centroid", help="sub-pixel centre estimator (default: centroid)")
    p.add_argument("--orientation", metavar="1:+1,2:-1",
                   help="rod order per camera (+1: rod 0 at the smallest u); needed without "
                        "DIR/rig.json")
    p.add_argument("--report", metavar="REPORT.csv", help="write the problems found per image")
    p.add_argument("--saturation-level", type=float, metavar="DN",
                   help="sensor clipping level (default: from manifest.json's sensor, the "
                        "lower of its full well and its ADC top; without a manifest, the "
                        "file's sample type: 255 or 65535)")
    p.add_argument("--rod-diameter-mm", type=float, default=None,
                   help="rod diameter, only to predict occlusions (default: a render "
                        "folder's, as its user knows it: DIR/manifest.json's rig; else "
                        f"{DEFAULT_ROD_DIAMETER_MM:g})")
    p.add_argument("--keep-flagged", action="store_true",
                   help="also write saturated and ambiguous rods")
    p.add_argument("--detector", metavar="NAME=VALUE,...",
                   help="detector parameters other than the defaults, e.g. min_separation_px=8 "
                        "(names: calib.detector_params.DetectorParams, docs/detection.md)")
    p.set_defaults(func=run_detect)
