"""The rig as data: cameras, target, plate, lasers, sensor, misalignment.

SYNOPSIS::

    from calib.rig import load_rig
    rig = load_rig()                                   # scenes/default.toml: the paper's set-up
    rig = load_rig("my_rig.toml")                      # overrides only the keys it sets
    rig = load_rig("out/render")                       # the rig a render was made with
    rig2 = rig.with_overrides({"sensor": {"read_noise_e": 30}})
    rig3 = rig.with_overrides({"misalignment.laser_offset_mm": [2.0, 0.0]})
    pts = rig.target.positions()                       # DataFrame(translation, rod, X_w, Y_w)
    rig.to_dict(); rig.content_hash()

The one reader of rig files: rendering (``sim``), the planner (:mod:`calib.plan_rig`),
the bias correction (:func:`calib.lasers.read_illumination`) and every ``--rig`` option
read a rig through :func:`load_rig`, so a file that renders is accepted everywhere and
gives the same lasers. A user file (or ``overrides`` dict) is deep-merged over
``scenes/default.toml`` (merge rules and the generic value checks: :mod:`calib.rig_toml`);
this module holds the rig's value objects and one validating builder per section.
Every key, its default and its source: ``docs/rig.md``. Units and frames:
``docs/conventions.md``.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from .beam_profile import check_profile
from .distortion import check_invertible
from .errors import LinescanError, RigError
from .limits import LIMITS
from .model import CameraParams
from .rig_optics import Optics, optics_from_dict
from .rig_sensor import Sensor, sensor_from_dict
from .rig_toml import check_keys, expand_dotted, merge, number, read_rig_source, read_toml, vector
from .rod_surface import MATTE, RodSurface, flatten_surface, split_surface
from .tolerances import ZERO, Tolerances, tolerances_from_dict

__all__ = ["Rig", "Target", "Plate", "PlateMap", "Laser", "Sensor", "Misalignment",
           "load_rig", "rig_from_dict", "default_rig_dict", "DEFAULT_RIG_PATH"]

#: The default rig file (package data of ``scenes``).
DEFAULT_RIG_PATH = Path(str(resources.files("scenes").joinpath("default.toml")))


# -- dataclasses -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """The rod target (paper, "Calibration Target"); lengths in mm."""

    rods: int
    spacing_mm: float
    rod_diameter_mm: float
    rod_height_mm: float
    rod_segments: int
    rod_reflectance: float
    translations: int
    placement: str | tuple[tuple[float, float], ...]
    field_x_mm: tuple[float, float]
    field_y_mm: tuple[float, float]
    surface: RodSurface = MATTE     # rod_surface ... rod_coat_ior (calib.rod_surface)

    def positions(self) -> pd.DataFrame:
        """Nominal rod positions on the coordinate map (what a user knows).

        Returns
        -------
        pandas.DataFrame
            ``translation, rod`` (int, 0-based), ``X_w, Y_w`` (mm), ordered by
            translation then rod. ``"zigzag"`` is :func:`calib.synthetic.target_points`;
            an explicit placement gives rod 0 of each translation, rods along ``+X_w``.
        """
        if self.placement == "zigzag":
            from .synthetic import target_points
            return target_points(self.translations, self.rods, self.spacing_mm,
                                 (self.field_x_mm, self.field_y_mm))
        rod = np.arange(self.rods)
        return pd.DataFrame({
            "translation": np.repeat(np.arange(len(self.placement)), self.rods),
            "rod": np.tile(rod, len(self.placement)),
            "X_w": np.concatenate([x0 + rod * self.spacing_mm for x0, _ in self.placement]),
            "Y_w": np.concatenate([np.full(self.rods, y0) for _, y0 in self.placement]),
        })


@dataclass(frozen=True)
class PlateMap:
    """The printed paper coordinate map pasted on the plate (diffuse)."""

    reflectance: float
    line_reflectance: float
    pitch_mm: float
    line_width_mm: float
    size_mm: tuple[float, float]


@dataclass(frozen=True)
class Plate:
    """Iron plate below the viewing plane; ``eta``/``k``: conductor IOR per RGB channel."""

    z_mm: float
    size_mm: tuple[float, float]
    thickness_mm: float
    center_mm: tuple[float, float]
    eta: tuple[float, float, float]
    k: tuple[float, float, float]
    map: PlateMap


@dataclass(frozen=True)
class Laser:
    """A line laser. ``offset_mm``/``tilt_deg`` mirror ``misalignment.laser_*[id - 1]``."""

    id: int
    position_mm: tuple[float, float, float]
    aim_mm: tuple[float, float, float]
    fan_deg: float
    thickness_mm: float
    wavelength_nm: float
    power: float
    profile: str = "flat"           # across the sheet (calib.beam_profile)
    offset_mm: float = 0.0
    tilt_deg: float = 0.0


@dataclass(frozen=True)
class Misalignment:
    """Tilts and offsets away from the paper's ideal rig (definitions: ``docs/rig.md``)."""

    camera_tilt_pixel_axis_deg: tuple[float, float]
    camera_tilt_optical_axis_deg: tuple[float, float]
    laser_offset_mm: tuple[float, float]
    laser_tilt_deg: tuple[float, float]
    rod_tilt_deg: float
    rod_tilt_azimuth_deg: float
    plate_tilt_deg: float
    plate_tilt_azimuth_deg: float

    @property
    def is_zero(self) -> bool:
        return all(np.all(np.asarray(getattr(self, f.name)) == 0) for f in fields(self))


@dataclass(frozen=True)
class Rig:
    """The whole rig; build it with :func:`load_rig`."""

    cameras: tuple[CameraParams, CameraParams]
    target: Target
    plate: Plate
    lasers: tuple[Laser, ...]
    sensor: Sensor
    misalignment: Misalignment
    optics: Optics                      # calib.rig_optics: the lens stop, speckle
    tolerances: Tolerances = ZERO       # calib.tolerances; as built vs nominal, 1σ

    def camera(self, camera_id: int) -> CameraParams:
        """The camera with ``id == camera_id`` (1 or 2)."""
        for cam in self.cameras:
            if cam.id == camera_id:
                return cam
        raise RigError(f"rig: no camera with id {camera_id!r} (ids are 1 and 2)")

    def to_dict(self) -> dict:
        """Fully resolved rig, JSON-able, in the TOML file's structure."""
        def plain(obj):
            if hasattr(obj, "__dataclass_fields__"):
                return {f.name: plain(getattr(obj, f.name)) for f in fields(obj)}
            if isinstance(obj, tuple | list):
                return [plain(v) for v in obj]
            return obj
        d = {name: plain(getattr(self, name)) for name in
             ("cameras", "target", "plate", "lasers", "sensor", "misalignment", "optics",
              "tolerances")}
        for las in d["lasers"]:      # the single source of these is [misalignment]
            las.pop("offset_mm")
            las.pop("tilt_deg")
        flatten_surface(d["target"])
        return d

    def content_hash(self) -> str:
        """sha256 (hex) of the canonical JSON of :meth:`to_dict`: equal rigs, equal hashes."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()

    def with_overrides(self, overrides: dict) -> Rig:
        """A new, validated rig with ``overrides`` (same structure as a rig file) merged in."""
        return rig_from_dict(merge(self.to_dict(), expand_dotted(overrides), ""))

    def replace(self, **sections) -> Rig:
        """A new, validated rig with whole sections replaced, e.g. ``replace(sensor=s)``.

        Laser offsets and tilts come from ``misalignment``: change them there.
        """
        try:
            new = dataclasses.replace(self, **sections)
        except TypeError as exc:
            raise RigError(f"rig: cannot replace: {exc}") from None
        return rig_from_dict(new.to_dict())


# -- loading -----------------------------------------------------------------------------------
def default_rig_dict() -> dict:
    """The default rig file parsed as a dict (a fresh copy).

    Parsed once per version of the file (its size and mtime): ~2.5 ms a parse, against
    0.2 ms a copy, and every ``load_rig`` starts from it."""
    try:
        st = DEFAULT_RIG_PATH.stat()
        key = (st.st_size, st.st_mtime_ns)
    except OSError:                     # read_toml says why, as a RigError
        key = None
    if key is None or _DEFAULT_PARSED.get("key") != key:
        _DEFAULT_PARSED.update(key=key, table=read_toml(DEFAULT_RIG_PATH))
    return copy.deepcopy(_DEFAULT_PARSED["table"])


_DEFAULT_PARSED: dict = {}


def load_rig(path=None, overrides: dict | None = None) -> Rig:
    """Default rig, with a user rig file and then ``overrides`` merged over it.

    Parameters
    ----------
    path : str or Path, optional
        A user rig TOML (overrides only the keys it sets), or a render folder, its
        ``manifest.json`` or ``rig.json`` (:func:`calib.rig_toml.read_rig_source`).
    overrides : dict, optional
        Further overrides, as a rig file; top-level keys may be dotted (``{"sensor.seed": 3}``).

    Raises
    ------
    RigError
        Unreadable or malformed TOML, unknown key, wrong type, impossible value;
        the message names the key.
    """
    d = default_rig_dict()
    if path is not None:
        d = merge(d, read_rig_source(path), "")
    if overrides:
        d = merge(d, expand_dotted(overrides), "")
    return rig_from_dict(d)


# -- validation: one builder per section (generic checks: calib.rig_toml) ---------------------
def _camera(d: dict) -> CameraParams:
    names = [f.name for f in fields(CameraParams)]
    where = f"cameras[{d.get('id')}]"
    check_keys(d, names, where)
    for n in names:
        number(d, n, where, integer=n in ("id", "width_px"))
    try:
        cam = CameraParams(**d)
        check_invertible(cam.k, *cam.xd_range())
    except LinescanError as exc:
        raise RigError(f"rig: {where}: {exc}") from None
    return cam


def _target(d: dict) -> Target:
    w = "target"
    d, surface = split_surface(d)
    check_keys(d, [f.name for f in fields(Target) if f.name != "surface"], w)
    rods = number(d, "rods", w, integer=True, lo=1)
    spacing = number(d, "spacing_mm", w, lo=0, lo_open=True)
    diam = number(d, "rod_diameter_mm", w, lo=0, lo_open=True)
    if rods > 1 and diam >= spacing:
        raise RigError(f"rig: target.rod_diameter_mm ({diam}) must be < spacing_mm ({spacing}): "
                       "rods would overlap")
    placement = d["placement"]
    translations = number(d, "translations", w, integer=True, lo=1, hi=LIMITS["translations"].hi)
    if isinstance(placement, str):
        if placement != "zigzag":
            raise RigError(f"rig: target.placement must be 'zigzag' or a list of [x0_mm, y0_mm], "
                           f"got {placement!r}")
    else:
        if not isinstance(placement, list) or not placement:
            raise RigError("rig: target.placement must be 'zigzag' or a non-empty list of "
                           "[x0_mm, y0_mm]")
        placement = tuple(vector({"placement": p}, "placement", w, 2) for p in placement)
        if translations > len(placement):    # the first `translations` placements are used
            raise RigError(f"rig: target.translations = {translations}, but target.placement "
                           f"lists only {len(placement)}; give {translations} placements, or "
                           "set placement = \"zigzag\" (scenes/zigzag.toml)")
        placement = placement[:translations]
    fx = vector(d, "field_x_mm", w, 2)
    fy = vector(d, "field_y_mm", w, 2)
    if not (fx[0] < fx[1] and fy[0] < fy[1]):
        raise RigError(f"rig: target.field_x_mm/field_y_mm must be increasing, got {fx}, {fy}")
    return Target(rods=rods, spacing_mm=spacing, rod_diameter_mm=diam, surface=surface,
                  rod_height_mm=number(d, "rod_height_mm", w, lo=0, lo_open=True),
                  rod_segments=number(d, "rod_segments", w, integer=True, lo=3),
                  rod_reflectance=number(d, "rod_reflectance", w, lo=0, hi=1),
                  translations=translations, placement=placement, field_x_mm=fx, field_y_mm=fy)


def _plate(d: dict) -> Plate:
    w = "plate"
    check_keys(d, [f.name for f in fields(Plate)], w)
    m = d["map"]
    check_keys(m, [f.name for f in fields(PlateMap)], "plate.map")
    pitch = number(m, "pitch_mm", "plate.map", lo=0, lo_open=True)
    pmap = PlateMap(reflectance=number(m, "reflectance", "plate.map", lo=0, hi=1),
                    line_reflectance=number(m, "line_reflectance", "plate.map", lo=0, hi=1),
                    pitch_mm=pitch,
                    line_width_mm=number(m, "line_width_mm", "plate.map", lo=0, hi=pitch,
                                       hi_open=True),
                    size_mm=vector(m, "size_mm", "plate.map", 2, lo=0, lo_open=True))
    return Plate(z_mm=number(d, "z_mm", w, hi=0, hi_open=True),
                 size_mm=vector(d, "size_mm", w, 2, lo=0, lo_open=True),
                 thickness_mm=number(d, "thickness_mm", w, lo=0, lo_open=True),
                 center_mm=vector(d, "center_mm", w, 2),
                 eta=vector(d, "eta", w, 3, lo=0, lo_open=True),
                 k=vector(d, "k", w, 3, lo=0), map=pmap)


def _laser(d: dict, mis: Misalignment, index: int) -> Laser:
    w = f"lasers[{d.get('id')}]"
    check_keys(d, ["id", "position_mm", "aim_mm", "fan_deg", "thickness_mm", "wavelength_nm",
                    "power", "profile"], w)
    lid = number(d, "id", w, integer=True)
    pos = vector(d, "position_mm", w, 3)
    aim = vector(d, "aim_mm", w, 3)
    if np.allclose(pos, aim):
        raise RigError(f"rig: {w}.aim_mm must differ from position_mm")
    return Laser(id=lid, position_mm=pos, aim_mm=aim,
                 fan_deg=number(d, "fan_deg", w, lo=0, hi=180, lo_open=True, hi_open=True),
                 thickness_mm=number(d, "thickness_mm", w, lo=0, lo_open=True),
                 wavelength_nm=number(d, "wavelength_nm", w, lo=0, lo_open=True),
                 power=number(d, "power", w, lo=0), profile=check_profile(d["profile"], w),
                 offset_mm=mis.laser_offset_mm[index], tilt_deg=mis.laser_tilt_deg[index])


def _misalignment(d: dict, n_lasers: int) -> Misalignment:
    w = "misalignment"
    check_keys(d, [f.name for f in fields(Misalignment)], w)
    ang = {"lo": -90, "hi": 90, "lo_open": True, "hi_open": True}
    return Misalignment(
        camera_tilt_pixel_axis_deg=vector(d, "camera_tilt_pixel_axis_deg", w, 2, **ang),
        camera_tilt_optical_axis_deg=vector(d, "camera_tilt_optical_axis_deg", w, 2, **ang),
        laser_offset_mm=vector(d, "laser_offset_mm", w, n_lasers),
        laser_tilt_deg=vector(d, "laser_tilt_deg", w, n_lasers, **ang),
        rod_tilt_deg=number(d, "rod_tilt_deg", w, **ang),
        rod_tilt_azimuth_deg=number(d, "rod_tilt_azimuth_deg", w),
        plate_tilt_deg=number(d, "plate_tilt_deg", w, **ang),
        plate_tilt_azimuth_deg=number(d, "plate_tilt_azimuth_deg", w))


def rig_from_dict(d: dict) -> Rig:
    """Validate a fully merged rig dict (the structure of ``to_dict``) and build the Rig."""
    check_keys({"tolerances": {}, **d}, [f.name for f in fields(Rig)], "rig")
    cams = d["cameras"]
    if not isinstance(cams, list) or not all(isinstance(c, dict) for c in cams) \
            or sorted(str(c.get("id")) for c in cams) != ["1", "2"]:
        raise RigError("rig: cameras must be two [[cameras]] tables with id = 1 and 2")
    cameras = tuple(sorted((_camera(c) for c in cams), key=lambda c: c.id))
    lasers_d = d["lasers"]
    if not isinstance(lasers_d, list) or not all(isinstance(e, dict) for e in lasers_d):
        raise RigError("rig: lasers must be an array of tables ([[lasers]])")
    mis = _misalignment(d["misalignment"], len(lasers_d))
    lasers = tuple(_laser(e, mis, i) for i, e in enumerate(lasers_d))
    if [las.id for las in lasers] != list(range(1, len(lasers) + 1)):
        raise RigError(f"rig: lasers ids must be 1..{len(lasers)} in order, "
                       f"got {[las.id for las in lasers]}")
    plate, target = _plate(d["plate"]), _target(d["target"])
    for las in lasers:      # a laser at or below the plate's top face lights no rod
        if las.position_mm[2] + las.offset_mm <= plate.z_mm:
            raise RigError(f"rig: lasers[{las.id}] is behind the plate (Z_w = "
                           f"{las.position_mm[2] + las.offset_mm:g} mm <= plate.z_mm = "
                           f"{plate.z_mm:g} mm)")
    return Rig(cameras=cameras, target=target, plate=plate, lasers=lasers,
               sensor=sensor_from_dict(d["sensor"]), misalignment=mis,
               optics=optics_from_dict(d["optics"]),
               tolerances=tolerances_from_dict(d.get("tolerances"), target, plate))
