"""The planner's view of a rig file: cameras, lasers, target and field (``docs/rig.md``).

SYNOPSIS::

    from calib.plan_rig import read_rig, zigzag_placement, layout_points
    rig = read_rig("my_rig.toml")          # over scenes/default.toml
    P = zigzag_placement(rig)              # (n, 2): rod 0's (X_w, Y_w) per translation, mm
    pts = layout_points(rig, P)            # translation, rod, X_w, Y_w

The rig file is read by the one rig reader, :func:`calib.rig.load_rig`, and validated
whole, as ``linescan render`` reads it. Units and frames: ``docs/conventions.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .errors import RigError
from .lasers import Illumination, illumination_from_rig
from .rig import DEFAULT_RIG_PATH, load_rig

#: The project's default rig file (``scenes/default.toml``).
DEFAULT_RIG = DEFAULT_RIG_PATH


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


def read_rig(path=None, translations: int | None = None) -> PlanRig:
    """The planner's view of a rig file, read by the one rig reader (:func:`calib.rig.load_rig`:
    merged over the default rig as ``linescan render`` reads it; a render folder gives the
    rig it was made with).

    ``translations`` overrides the file's (and then the placement is the zigzag unless
    the file lists that many pairs).

    Raises
    ------
    RigError
        What :func:`calib.rig.load_rig` refuses; fewer than 2 translations; fewer than 2
        rods; a field the target cannot fit in.
    """
    rig = load_rig(path)
    t = rig.target
    placement = t.placement
    n = t.translations if isinstance(placement, str) else len(placement)
    if translations is not None:
        n = int(translations)
        if placement != "zigzag" and len(placement) != n:
            placement = "zigzag"
    if n < 2:
        raise RigError(f"need at least 2 translations, got {n}: one placement of the straight "
                       "target is collinear and cannot calibrate a camera")
    if t.rods < 2:
        raise RigError(f"rig: the planner needs target.rods >= 2, got {t.rods}")
    fx, fy = t.field_x_mm, t.field_y_mm
    if fx[1] - fx[0] < (t.rods - 1) * t.spacing_mm:
        raise RigError(f"impossible field: X_w {fx[0]:g}..{fx[1]:g}, Y_w {fy[0]:g}..{fy[1]:g} mm "
                       f"cannot hold a target of {t.rods} rods {t.spacing_mm:g} mm apart")
    return PlanRig(cameras=rig.cameras, lasers=tuple(rig.to_dict()["lasers"]), rods=t.rods,
                   spacing_mm=t.spacing_mm, rod_diameter_mm=t.rod_diameter_mm, translations=n,
                   placement=placement, field_mm=(fx, fy),
                   illumination=illumination_from_rig(rig))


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
