"""The rig as built, drawn from the nominal rig and its ``[tolerances]``, and what the user knows.

SYNOPSIS::

    from calib.rig import load_rig
    from calib.tolerances import TYPICAL
    from sim.as_built import cut_points, draw
    rig = load_rig(overrides={"tolerances": TYPICAL})
    ab = draw(rig, np.random.SeedSequence(7))
    ab.rig                      # as built: drawn cameras and lasers (render, truth)
    ab.known                    # as known: design cameras, measured lasers and rod diameter
    built = ab.place(rig.target.positions(), "wang2022")   # the as-built positions table
    P = cut_points(ab.rig, built)                  # (N, 2) mm: where the viewing plane cuts
    tests = ab.test_rods(points_mm)                # the Table 2 rods as they really stand

**The as-built positions table** (the hand-over to the renderer and the truth): one row
per rod per translation, ``translation, rod`` (int), ``X_w, Y_w`` (mm, where the rod's
foot stands on the plate), and optional columns, each absent ⇒ the nominal geometry
exactly: ``diameter_mm`` (that rod's diameter), ``axis_dx, axis_dy`` (the rod axis's
``X_w`` and ``Y_w`` components per unit of its ``Z_w`` component: its own tilt, added to
the slope that ``misalignment.rod_tilt_deg`` and the plate tilt give), ``foot_dz_mm``
(the plate top at the foot relative to ``plate.z_mm``, positive up: bow and twist).
:func:`feet_and_axes` is the one definition of the rod axis from that table;
:func:`cut_points` the one definition of where it crosses ``Z_w = 0``.

**The draw** (:func:`draw`; each key's meaning: ``docs/rig.md``, "[tolerances]"). From
one ``numpy.random.SeedSequence`` (a trial's ``as_built`` stream,
:mod:`experiments.seeds`), with one child stream per source, so a source's draw does not
change when another tolerance is switched on:

* cameras: ``tx_mm, tz_mm`` (``camera_position_mm``), ``theta_deg``, ``alpha_px``
  (relative), ``u0_px``; the distortion is the design's;
* lasers: ``position_mm`` moved in ``X_w, Y_w`` (``laser_position_mm``); the sheet stays
  in the viewing plane (a sheet 1 mm out of it leaves the rods dark: ``docs/rig.md``);
* the printed map: the mark at map coordinate ``p`` really is at
  ``c + (1 + s) (p - c) + δ(p)`` (``c``: the plate centre; ``s``: ``map_scale_ppm``
  per axis; ``δ``: four random plane waves of wavelength ``map_distortion_wavelength_mm``
  scaled to an RMS of ``map_distortion_mm`` per axis);
* the placement (:meth:`AsBuilt.place`): per translation the target is turned about its
  centre (``map_placement_rot_deg``) and shifted (``map_placement_mm``), each rod off by
  ``rod_position_mm``, all in map coordinates, then mapped through the print;
* the rods: each physical rod (``rod`` index of the target; a single rod stands in for
  rod 0, the Table 2 rod is its own) has a diameter (``rod_diameter_mm``) and an own tilt
  (``rod_tilt_deg`` per axis), the same at every translation;
* the plate: ``z = b_x x̂² + b_y ŷ² + w x̂ ŷ`` above ``plate.z_mm`` (``x̂, ŷ``: coordinates
  about the plate centre over its half size; ``b``: ``plate_bow_mm``, ``w``:
  ``plate_twist_mm``); a rod stands normal to it (its slope adds to ``axis_dx, axis_dy``);
* what the user knows (:attr:`AsBuilt.known`): the nominal rig with the lasers at their
  as-built position plus the user's measurement error (``laser_measurement_mm``) and the
  rod diameter as the mean of the target's rods plus a caliper error
  (``rod_diameter_measurement_mm``), and the PSF plus the error of its estimate
  (``psf_measurement_px``, clipped at 0). Its cameras are the design ones; its map
  coordinates are the nominal ones.

With every tolerance zero the draw is the nominal rig itself: ``rig``, ``known`` and the
placed table's ``X_w, Y_w`` equal the nominal ones bit for bit, no optional column.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, fields

import numpy as np
import pandas as pd

from . import geometry as geo

__all__ = ["cut_points", "feet_and_axes", "draw", "AsBuilt", "OPTIONAL_COLUMNS", "STREAMS",
           "as_built_seed", "AS_BUILT_STREAM"]

#: Optional columns of the as-built positions table (absent: the nominal geometry).
OPTIONAL_COLUMNS = ("diameter_mm", "axis_dx", "axis_dy", "foot_dz_mm")


def feet_and_axes(rig, positions: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Rod feet and unit axes, world frame, of an as-built positions table.

    :func:`sim.geometry.rod_axes` (plate tilt, ``misalignment.rod_tilt_deg``), then the
    table's ``foot_dz_mm`` added to the foot's ``Z_w`` and its ``axis_dx, axis_dy`` added
    to the axis's slope (components per unit ``Z_w``).

    Parameters
    ----------
    rig : calib.rig.Rig
    positions : DataFrame with ``X_w, Y_w`` (mm) and optionally :data:`OPTIONAL_COLUMNS`

    Returns
    -------
    foot : ndarray, shape (N, 3), mm
    axis : ndarray, shape (N, 3), unit
    """
    foot, axis = geo.rod_axes(rig, positions)
    if "foot_dz_mm" in positions:
        foot[:, 2] += positions["foot_dz_mm"].to_numpy(float)
    if "axis_dx" in positions or "axis_dy" in positions:
        n = len(foot)
        slope = axis[:, :2] / axis[:, 2:3]
        slope[:, 0] += positions["axis_dx"].to_numpy(float) if "axis_dx" in positions else 0.0
        slope[:, 1] += positions["axis_dy"].to_numpy(float) if "axis_dy" in positions else 0.0
        axis = np.column_stack([slope, np.ones(n)])
        axis /= np.linalg.norm(axis, axis=1)[:, None]
    return foot, axis


def cut_points(rig, positions: pd.DataFrame) -> np.ndarray:
    """Where each rod's axis crosses the viewing plane ``Z_w = 0``, mm: shape (N, 2).

    The one definition of the point analytic data project and the truth scores (the
    contract of ``docs/rig.md``, "[tolerances]"). Without optional columns, plate tilt or
    rod tilt it is the table's ``X_w, Y_w`` exactly.

    Parameters
    ----------
    rig : calib.rig.Rig
        The rig as built (its plate and ``misalignment``).
    positions : DataFrame
        The as-built positions table (module docstring).
    """
    foot, axis = feet_and_axes(rig, positions)
    s = -foot[:, 2] / axis[:, 2]
    return foot[:, :2] + s[:, None] * axis[:, :2]


#: The ``as_built`` stream's number in :data:`experiments.seeds.STREAMS`.
AS_BUILT_STREAM = 5
#: Child streams of one draw (values are part of the draw's identity: never renumber).
STREAMS = {"cameras": 0, "lasers": 1, "laser_measurement": 2, "diameter_measurement": 3,
           "map": 4, "plate": 5, "rods": 6, "test_rod": 7,
           "place_wang2022": 8, "place_ma2014": 9, "place_test": 10, "psf_measurement": 11}
#: Plane waves of the print's smooth distortion (our choice: enough for a field that is
#: not one wave, few enough to stay smooth).
DISTORTION_WAVES = 4


def _child(ss: np.random.SeedSequence, name: str) -> np.random.Generator:
    """The generator of one named child stream of the draw (a name outside :data:`STREAMS`
    gets a stable number from its sha256)."""
    k = STREAMS.get(name)
    if k is None:
        k = 1000 + int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little")
    return np.random.default_rng(np.random.SeedSequence(ss.entropy,
                                                        spawn_key=(*ss.spawn_key, k)))


def _add(value, sigma: float, z):
    """``value + sigma z``, or ``value`` itself when ``sigma == 0`` (bit for bit)."""
    return value if sigma == 0 else value + sigma * z


@dataclass(frozen=True)
class AsBuilt:
    """One draw of the rig as built, and what its user knows (module docstring).

    Attributes
    ----------
    nominal : calib.rig.Rig
        The rig file: design cameras, nominal lasers, its tolerances.
    rig : calib.rig.Rig
        As built: drawn cameras and lasers, no tolerances (render it, score against it).
    known : calib.rig.Rig
        As known: the nominal rig with the measured lasers and rod diameter (detection,
        planning, the bias correction).
    seed : dict
        ``entropy`` and ``spawn_key`` of the draw's SeedSequence.
    rods : pandas.DataFrame
        Per physical rod ``rod``: ``diameter_mm``, ``tilt_dx, tilt_dy`` (own slope).
    """

    nominal: object
    rig: object
    known: object
    seed: dict
    rods: pd.DataFrame
    _ss: np.random.SeedSequence = field(repr=False)
    _map: dict = field(repr=False)
    _plate: tuple = field(repr=False)

    @property
    def is_nominal(self) -> bool:
        """True when every tolerance is zero: the draw is the nominal rig."""
        return self.nominal.tolerances.is_zero

    def print_to_world(self, xy_map) -> np.ndarray:
        """Where the printed mark of each map coordinate really is, mm: (N, 2) → (N, 2)."""
        P = np.asarray(xy_map, float).reshape(-1, 2)
        tol = self.nominal.tolerances
        c = np.asarray(self.nominal.plate.center_mm, float)
        out = P
        if any(tol.map_scale_ppm):
            out = c + (P - c) * (1.0 + 1e-6 * self._map["scale_ppm"])
        if tol.map_distortion_mm > 0:
            m = self._map
            phase = 2 * np.pi * (P @ m["k"].T) / tol.map_distortion_wavelength_mm + m["phi"]
            out = out + tol.map_distortion_mm * np.sqrt(2.0 / DISTORTION_WAVES) * (
                np.cos(phase) @ m["amp"])
        return out

    def _stand(self, placed_map: pd.DataFrame, rods: np.ndarray) -> pd.DataFrame:
        """The table of rods standing on map coordinates ``placed_map`` (``X_w, Y_w``)."""
        tol = self.nominal.tolerances
        out = placed_map.copy()
        xy = self.print_to_world(out[["X_w", "Y_w"]].to_numpy(float))
        out["X_w"], out["Y_w"] = xy[:, 0], xy[:, 1]
        if tol.rod_diameter_mm > 0:                     # self.rods is indexed by rod
            out["diameter_mm"] = self.rods["diameter_mm"].to_numpy()[rods]
        dx = self.rods["tilt_dx"].to_numpy()[rods] if tol.rod_tilt_deg > 0 else 0.0
        dy = self.rods["tilt_dy"].to_numpy()[rods] if tol.rod_tilt_deg > 0 else 0.0
        if tol.plate_bow_mm > 0 or tol.plate_twist_mm > 0:
            bx, by, w = self._plate
            c = np.asarray(self.nominal.plate.center_mm, float)
            h = 0.5 * np.asarray(self.nominal.plate.size_mm, float)
            x, y = (xy[:, 0] - c[0]) / h[0], (xy[:, 1] - c[1]) / h[1]
            out["foot_dz_mm"] = bx * x**2 + by * y**2 + w * x * y
            dx = dx - (2 * bx * x + w * y) / h[0]       # the rod stands normal to the plate
            dy = dy - (2 * by * y + w * x) / h[1]
        if tol.rod_tilt_deg > 0 or tol.plate_bow_mm > 0 or tol.plate_twist_mm > 0:
            out["axis_dx"] = np.broadcast_to(dx, len(out)).astype(float)
            out["axis_dy"] = np.broadcast_to(dy, len(out)).astype(float)
        return out.reset_index(drop=True)

    def place(self, map_positions: pd.DataFrame, protocol: str = "wang2022") -> pd.DataFrame:
        """Where the rods of ``map_positions`` really stand: the as-built positions table.

        Parameters
        ----------
        map_positions : DataFrame ``translation, rod, X_w, Y_w``
            The map coordinates the user places the rods on (mm), e.g. a method's
            ``calibration_points``.
        protocol : str
            Names the placement's own stream (``place_<protocol>``), so each protocol's
            placements are drawn independently of the others.

        Returns
        -------
        pandas.DataFrame
            The as-built positions table (module docstring), in the rows' order.
        """
        tol = self.nominal.tolerances
        pos = map_positions.reset_index(drop=True)
        rods = np.clip(pos["rod"].to_numpy(int), 0, self.nominal.target.rods - 1)
        if self.is_nominal:
            return pos[["translation", "rod", "X_w", "Y_w"]].copy()
        rng = _child(self._ss, f"place_{protocol}")
        xy = pos[["X_w", "Y_w"]].to_numpy(float)
        groups, g = np.unique(pos["translation"].to_numpy(int), return_inverse=True)
        off = rng.standard_normal((len(groups), 2))          # per translation
        rot = rng.standard_normal(len(groups))
        e = rng.standard_normal((len(xy), 2))                # per rod
        if tol.map_placement_rot_deg > 0:                    # about each target's centre
            n = np.bincount(g, minlength=len(groups))[:, None]
            c = np.column_stack([np.bincount(g, xy[:, k], len(groups)) for k in (0, 1)]) / n
            a = math.radians(tol.map_placement_rot_deg) * rot[g]
            d = xy - c[g]
            xy = c[g] + np.column_stack([np.cos(a) * d[:, 0] - np.sin(a) * d[:, 1],
                                         np.sin(a) * d[:, 0] + np.cos(a) * d[:, 1]])
        xy = _add(_add(xy, tol.map_placement_mm, off[g]), tol.rod_position_mm, e)
        return self._stand(pos[["translation", "rod"]].assign(X_w=xy[:, 0], Y_w=xy[:, 1]),
                           rods)

    def test_rods(self, points_mm) -> pd.DataFrame:
        """Table 2's test rods as they really stand: one rod per point, each off its map
        point by ``test_placement_mm`` per axis, then through the print.

        Parameters
        ----------
        points_mm : array, shape (M, 2)
            The map points, mm.

        Returns
        -------
        pandas.DataFrame
            The as-built positions table, ``translation`` = point index (0-based), rod 0.
        """
        P = np.asarray(points_mm, float).reshape(-1, 2)
        base = pd.DataFrame({"translation": np.arange(len(P)), "rod": 0,
                             "X_w": P[:, 0], "Y_w": P[:, 1]})
        if self.is_nominal:
            return base
        tol = self.nominal.tolerances
        e = _child(self._ss, "place_test").standard_normal((len(P), 2))
        xy = _add(P, tol.test_placement_mm, e)
        out = self._stand(base.assign(X_w=xy[:, 0], Y_w=xy[:, 1]),
                          np.full(len(P), self.nominal.target.rods))
        return out

    def manifest(self) -> dict:
        """JSON-able record of the draw: its seed, the rig as built and the rods' table.

        The rig as known is not in it: a render's manifest keeps that at its top level,
        ``known_rig``, the one table ``--rig RENDER_DIR`` reads
        (:func:`calib.rig_toml.read_rig_source`), so that no reader of the user's rig ever
        opens this record."""
        return {"seed": self.seed, "as_built_rig": self.rig.to_dict(),
                "rods": self.rods.to_dict(orient="list")}


def _cameras(rig, tol, rng) -> list[dict]:
    out = []
    for cam in rig.cameras:
        z = rng.standard_normal(5)
        out.append({"id": cam.id,
                    "tx_mm": _add(cam.tx_mm, tol.camera_position_mm, z[0]),
                    "tz_mm": _add(cam.tz_mm, tol.camera_position_mm, z[1]),
                    "theta_deg": _add(cam.theta_deg, tol.camera_theta_deg, z[2]),
                    "alpha_px": _add(cam.alpha_px, 0.01 * tol.camera_alpha_pct * cam.alpha_px,
                                     z[3]),
                    "u0_px": _add(cam.u0_px, tol.camera_u0_px, z[4])})
    return out


def _lasers(lasers, sigma: float, rng) -> list[dict]:
    out = []
    for las in lasers:
        z = rng.standard_normal(2)
        x, y, zz = las.position_mm
        out.append({"id": las.id, "position_mm": [_add(x, sigma, z[0]), _add(y, sigma, z[1]),
                                                  zz]})
    return out


def as_built_seed(seed: int) -> np.random.SeedSequence:
    """The draw's seed of a render made with ``seed`` (``linescan render``): the
    ``as_built`` stream of point 0, trial 0 (:mod:`experiments.seeds`: spawn key
    ``(0, 0, 5)``), so a render and trial 0 of an experiment on the same seed draw the
    same rig."""
    return np.random.SeedSequence(int(seed), spawn_key=(0, 0, AS_BUILT_STREAM))


def draw(rig, seed_sequence: np.random.SeedSequence) -> AsBuilt:
    """Draw the rig as built from ``rig`` (nominal, with its ``[tolerances]``).

    Parameters
    ----------
    rig : calib.rig.Rig
        The nominal rig.
    seed_sequence : numpy.random.SeedSequence
        The draw's seed (a trial's ``as_built`` stream, :func:`experiments.seeds.seed_sequence`).

    Returns
    -------
    AsBuilt
        With every tolerance zero, ``rig`` and ``known`` are the nominal rig itself.
    """
    tol = rig.tolerances
    ss = seed_sequence
    seed = {"entropy": int(ss.entropy), "spawn_key": [int(k) for k in ss.spawn_key]}
    n = rig.target.rods + 1                      # the target's rods, then the Table 2 rod
    g = _child(ss, "rods")
    zd, zt = g.standard_normal(n), g.standard_normal((n, 2))
    rods = pd.DataFrame({"rod": np.arange(n),
                         "diameter_mm": _add(np.full(n, rig.target.rod_diameter_mm),
                                             tol.rod_diameter_mm, zd),
                         "tilt_dx": np.tan(np.radians(tol.rod_tilt_deg * zt[:, 0])),
                         "tilt_dy": np.tan(np.radians(tol.rod_tilt_deg * zt[:, 1]))})
    g = _child(ss, "map")
    k_ang = g.uniform(0, 2 * np.pi, DISTORTION_WAVES)
    map_ = {"scale_ppm": np.asarray(tol.map_scale_ppm) * g.standard_normal(2),
            "k": np.column_stack([np.cos(k_ang), np.sin(k_ang)]),
            "phi": g.uniform(0, 2 * np.pi, DISTORTION_WAVES),
            "amp": g.standard_normal((DISTORTION_WAVES, 2))}
    map_["amp"] /= np.sqrt(np.mean(map_["amp"] ** 2, axis=0))   # RMS 1 per axis
    zp = _child(ss, "plate").standard_normal(3)
    plate = (tol.plate_bow_mm * zp[0], tol.plate_bow_mm * zp[1], tol.plate_twist_mm * zp[2])
    if tol.is_zero:
        built = known = rig
    else:
        zero = type(tol)()           # the rig as built is what it is: no tolerances left
        over = {"tolerances": {f.name: list(getattr(zero, f.name)) if f.name == "map_scale_ppm"
                               else getattr(zero, f.name) for f in fields(zero)},
                "cameras": _cameras(rig, tol, _child(ss, "cameras")),
                "lasers": _lasers(rig.lasers, tol.laser_position_mm, _child(ss, "lasers"))}
        built = rig.with_overrides(over)
        d_rods = rods["diameter_mm"].to_numpy()[:rig.target.rods]
        d_meas = (rig.target.rod_diameter_mm if tol.rod_diameter_mm == 0
                  else float(np.mean(d_rods)))
        d_meas = _add(d_meas, tol.rod_diameter_measurement_mm,
                      _child(ss, "diameter_measurement").standard_normal())
        psf = _add(rig.sensor.psf_sigma_px, tol.psf_measurement_px,
                   _child(ss, "psf_measurement").standard_normal())
        known = rig.with_overrides({
            "lasers": _lasers(built.lasers, tol.laser_measurement_mm,
                              _child(ss, "laser_measurement")),
            "target": {"rod_diameter_mm": float(d_meas)},
            "sensor": {"psf_sigma_px": float(max(psf, 0.0))}})
    return AsBuilt(nominal=rig, rig=built, known=known, seed=seed, rods=rods, _ss=ss,
                   _map=map_, _plate=plate)
