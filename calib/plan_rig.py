"""The planner's view of a rig file: cameras, lasers, target and field (``docs/rig.md``).

SYNOPSIS::

    from calib.plan_rig import read_rig, zigzag_placement, layout_points
    rig = read_rig("my_rig.toml")          # over scenes/default.toml
    P = zigzag_placement(rig)              # (n, 2): rod 0's (X_w, Y_w) per translation, mm
    pts = layout_points(rig, P)            # translation, rod, X_w, Y_w

``calib`` cannot import ``sim`` (the layering is experiments → sim → calib), so the
keys the planner and the bias model need are read here with ``tomllib``; ``sim.rig``
validates the whole file when it renders. Units and frames: ``docs/conventions.md``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import RigError
from .lasers import Illumination, illumination_from_rig_dict
from .model import CameraParams

#: The project's default rig file.
DEFAULT_RIG = Path(__file__).resolve().parents[1] / "scenes" / "default.toml"
_CAM_KEYS = ("id", "alpha_px", "u0_px", "theta_deg", "tx_mm", "tz_mm", "k0", "k1", "k2",
             "width_px")
@dataclass(frozen=True)
class PlanRig:
    """What the planner needs of a rig (read by :func:`read_rig`).

    ``cameras`` (CameraParams, CameraParams); ``lasers``: tuple of dicts as in
    the rig file (``position_mm``, ``aim_mm``, …); ``rods``; ``spacing_mm``;
    ``rod_diameter_mm``; ``translations``; ``placement``: ``"zigzag"`` or an
    (n, 2) tuple of rod 0's (X_w, Y_w), mm; ``field_mm`` ((X_min, X_max), (Y_min, Y_max));
    ``illumination``: the :class:`calib.lasers.Illumination` of the same rig file
    (lasers, rod diameter, PSF) that the bias model needs.
    """

    cameras: tuple
    lasers: tuple
    rods: int
    spacing_mm: float
    rod_diameter_mm: float
    translations: int
    placement: object
    field_mm: tuple
    illumination: Illumination | None = None


def _load(path) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise RigError(f"{path}: not a valid TOML rig file: {exc}") from None


def read_rig(path=None, translations: int | None = None) -> PlanRig:
    """The planner's view of a rig file (``docs/rig.md``) over the default rig.

    Only the keys the planner needs are read: ``[[cameras]]`` (merged by id),
    ``[[lasers]]`` (by id) and ``[target]``. ``translations`` overrides the
    file's (and then the placement is the zigzag unless the file lists n pairs).

    Raises
    ------
    RigError
        An unreadable file, an unknown ``[target]`` key, a bad placement (``"zigzag"`` or a list of
        ``[x0_mm, y0_mm]``), fewer than 2 translations, a field the target
        cannot fit in.
    """
    d = _load(DEFAULT_RIG)
    if path is not None:
        user = _load(path)
        for key in ("cameras", "lasers"):
            by_id = {e["id"]: dict(e) for e in d.get(key, [])}
            for e in user.get(key, []):
                if "id" not in e:
                    raise RigError(f"{path}: every [[{key}]] entry needs an id")
                by_id.setdefault(e["id"], {}).update(e)
            d[key] = list(by_id.values())
        unknown = sorted(set(user.get("target", {})) - set(d["target"]))
        if unknown:   # the default rig names every [target] key
            raise RigError(f"{path}: unknown key(s) in [target]: {', '.join(unknown)}; known: "
                           f"{', '.join(d['target'])}")
        d["target"] = {**d["target"], **user.get("target", {})}
        for key in ("sensor", "misalignment", "plate"):     # what the bias model reads
            if isinstance(user.get(key), dict):
                d[key] = {**d.get(key, {}), **user[key]}
    t = d["target"]
    try:
        cams = tuple(CameraParams(**{k: c[k] for k in _CAM_KEYS if k in c})
                     for c in sorted(d["cameras"], key=lambda c: c["id"]))
        fx, fy = (tuple(float(v) for v in t[k]) for k in ("field_x_mm", "field_y_mm"))
        rods, spacing = int(t["rods"]), float(t["spacing_mm"])
        diameter = float(t["rod_diameter_mm"])
    except (KeyError, TypeError, ValueError) as exc:
        raise RigError(f"rig: bad or missing key: {exc}") from None
    placement = t.get("placement", "zigzag")
    n = int(t.get("translations", 7))
    if isinstance(placement, str):
        if placement != "zigzag":
            raise RigError(f"rig: target.placement must be 'zigzag' or a list of [x0_mm, y0_mm], "
                           f"got {placement!r}")
    else:
        try:
            placement = tuple((float(x), float(y)) for x, y in placement)
        except (TypeError, ValueError):
            raise RigError("rig: target.placement must be 'zigzag' or a list of "
                           "[x0_mm, y0_mm] pairs") from None
        n = len(placement)
    if translations is not None:
        n = int(translations)
        if placement != "zigzag" and len(placement) != n:
            placement = "zigzag"
    if n < 2:
        raise RigError(f"need at least 2 translations, got {n}: one placement of the straight "
                       "target is collinear and cannot calibrate a camera")
    if rods < 2 or not (spacing > 0 and diameter > 0):
        raise RigError(f"rig: need rods >= 2, spacing_mm > 0, rod_diameter_mm > 0, got "
                       f"{rods}, {spacing}, {diameter}")
    if fx[1] - fx[0] < (rods - 1) * spacing or fy[1] <= fy[0]:
        raise RigError(f"impossible field: X_w {fx[0]:g}..{fx[1]:g}, Y_w {fy[0]:g}..{fy[1]:g} mm "
                       f"cannot hold a target of {rods} rods {spacing:g} mm apart")
    if len(cams) != 2 or [c.id for c in cams] != [1, 2]:
        raise RigError("rig: need cameras with ids 1 and 2")
    ill = illumination_from_rig_dict(d, str(path or DEFAULT_RIG))
    return PlanRig(cameras=cams, lasers=tuple(d.get("lasers", [])), rods=rods, spacing_mm=spacing,
                   rod_diameter_mm=diameter, translations=n, placement=placement,
                   field_mm=(fx, fy), illumination=ill)


def zigzag_placement(rig: PlanRig, n: int | None = None) -> np.ndarray:
    """Rod 0 of the default zigzag (``calib.synthetic.target_points``), shape (n, 2), mm."""
    n = rig.translations if n is None else n
    (x_lo, x_hi), (y_lo, y_hi) = rig.field_mm
    ys = np.linspace(y_lo, y_hi, n)
    xs = [x_lo if j % 2 == 0 else x_hi - (rig.rods - 1) * rig.spacing_mm for j in range(n)]
    return np.column_stack([xs, ys])


def rig_placement(rig: PlanRig) -> np.ndarray:
    """The rig's own placement, shape (n, 2), mm."""
    if isinstance(rig.placement, str):
        return zigzag_placement(rig)
    return np.asarray(rig.placement, dtype=float)


def layout_points(rig: PlanRig, placement) -> pd.DataFrame:
    """Rod positions ``translation, rod, X_w, Y_w`` (mm) of a placement (n, 2)."""
    P = np.asarray(placement, dtype=float).reshape(-1, 2)
    rod = np.arange(rig.rods)
    return pd.DataFrame({"translation": np.repeat(np.arange(len(P)), rig.rods),
                         "rod": np.tile(rod, len(P)),
                         "X_w": (P[:, :1] + rod * rig.spacing_mm).ravel(),
                         "Y_w": np.repeat(P[:, 1], rig.rods)})


def field_points(rig: PlanRig, nx: int = 11, ny: int = 9):
    """The field grid where σ is predicted, ``(X_w, Y_w)`` each shape (nx·ny,), mm."""
    (x_lo, x_hi), (y_lo, y_hi) = rig.field_mm
    gx, gy = np.meshgrid(np.linspace(x_lo, x_hi, nx), np.linspace(y_lo, y_hi, ny))
    return gx.ravel(), gy.ravel()
