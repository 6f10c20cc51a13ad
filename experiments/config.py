"""Sweep configs: a small TOML holding only what differs from the default rig.

SYNOPSIS::

    cfg = config.load_config("experiments/noise.toml")
    for pt in cfg.points():        # one per swept value, in file order
        pt.index, pt.sweep, pt.x, pt.overrides, pt.n_translations, pt.analytic_sigma_px

File format (see ``docs/experiments.md``)::

    name = "noise"                 # report name: reports/<name>.{md,png}
    seed = 1                       # every trial's seeds derive from it (experiments.seeds)
    trials = 8                     # default --trials
    spp = 64                       # default --spp of rendered trials
    [rig]                          # overrides of scenes/default.toml (only what differs)
    [[sweep]]                      # one or more one-dimensional sweeps
    name = "read_noise"            # sub-sweep name
    param = "read_noise_e"         # results column holding the swept value
    values = [0.0, 20.0, 200.0]
    paper = 20.0                   # the paper's (or default rig's) operating point
    analytic_sigma_px = 0.43       # σ of the analytic arm without rendering: number, list, "$x"
    analytic_only = false          # true: this sub-sweep has no rendered arm
    x_axis = "detection_rms_px"    # optional: plot against this results column instead
    [sweep.set]                    # rig keys (dotted) set per value; "$x" is the value
    "sensor.read_noise_e" = "$x"
    [sweep.supplied]               # optional: what the bias correction is *told*, when it
    laser_dx_mm = "$x"             # differs from the rig that renders (SUPPLIED_KEYS)

``vary_render_seed`` (top level, default true) draws the renderer's Monte Carlo seed per
trial, so the error bars hold the render noise too; false: one per config (cache reuse).

**Supplied illumination.** A rendered point runs each method uncorrected and with the
detection-bias correction told the lasers, rod diameter and PSF as the user knows them
(arm ``exact``: the rig's own without ``[tolerances]``; with them, each trial's measured
ones, :attr:`sim.as_built.AsBuilt.known`, as ``calibrate --rig RENDER_DIR`` reads them).
A sub-sweep with ``[sweep.supplied]`` runs a third arm per method (``supplied``): the
correction told an :class:`calib.lasers.Illumination` that :func:`apply_supplied` derives
from that one. Keys (:data:`SUPPLIED_KEYS`), each a number, ``"$x"`` or a list
of those with one entry per laser:

- ``laser_dx_mm``, ``laser_dy_mm``: added to each laser's ``position_mm`` (X_w, Y_w), mm;
- ``rod_diameter_delta_mm``: added to the rod diameter, mm (one number);
- ``laser_offset_mm``: the sheet offset the user believes, replacing the rig's, mm (an
  unknown offset: render with ``misalignment.laser_offset_mm`` set, supply 0).
"""

from __future__ import annotations

import copy
import json
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from calib.errors import InputError
from calib.limits import LIMITS

from . import protocol

_TOP_KEYS = {"name", "description", "seed", "trials", "spp", "rig", "sweep", "tiny",
             "vary_render_seed"}
_SWEEP_KEYS = {"name", "param", "values", "paper", "analytic_sigma_px", "x_axis", "set", "label",
               "analytic_only", "supplied"}
#: ``[sweep.supplied]`` keys: how the Illumination given to the correction differs from
#: the rig's (:func:`apply_supplied`). Per-laser keys take a number or one per laser.
SUPPLIED_KEYS = {"laser_dx_mm": "per_laser", "laser_dy_mm": "per_laser",
                 "laser_offset_mm": "per_laser", "rod_diameter_delta_mm": "scalar"}
#: Results columns a sweep's ``param`` may not shadow.
RESERVED = {"config", "sweep", "point", "x", "trial", "data", "method", "status", "seed",
            "sigma_px", "detection_rms_px"}


class ConfigError(InputError):
    """A sweep config is malformed; the message names the file and the key."""


@dataclass(frozen=True)
class SweepPoint:
    """One swept value of one sub-sweep: everything a trial needs beyond its seeds.

    Attributes
    ----------
    index : int
        0-based position over all sub-sweeps (part of the seeds' spawn key).
    sweep, param : str
        Sub-sweep name and the results column of the swept value.
    x : float
        The swept value.
    overrides : dict
        Rig overrides (dotted keys) of this point, config ``[rig]`` included.
    n_translations : int
        Target translations (``target.translations`` after overrides).
    analytic_sigma_px : float
        σ of the analytic arm when no rendered trial sets it, px.
    analytic_only : bool
        No rendered arm for this point (the analytic arm then uses
        ``analytic_sigma_px``).
    supplied : dict
        ``[sweep.supplied]`` with ``"$x"`` replaced by the value (:data:`SUPPLIED_KEYS`);
        empty: no ``supplied`` arm.
    """

    index: int
    sweep: str
    param: str
    x: float
    overrides: dict
    n_translations: int
    analytic_sigma_px: float
    analytic_only: bool = False
    supplied: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SweepConfig:
    """A parsed sweep config (see the module docstring for the format)."""

    path: str
    name: str
    seed: int
    trials: int
    spp: int | None
    rig: dict
    sweeps: tuple
    tiny: dict
    description: str = ""
    vary_render_seed: bool = True

    def points(self, tiny: bool = False) -> list[SweepPoint]:
        """Every swept value in file order (tiny: first and last of each sub-sweep)."""
        out, index = [], 0
        for sw in self.sweeps:
            vals = list(sw["values"])
            sig = sw.get("analytic_sigma_px", protocol.SIGMA_PX)
            sigs = list(sig) if isinstance(sig, list) else [sig] * len(vals)
            sigs = [x if s == "$x" else s for x, s in zip(vals, sigs)]
            keep = {0, len(vals) - 1} if tiny else set(range(len(vals)))
            for i, (x, s) in enumerate(zip(vals, sigs)):
                if i in keep:
                    ov = _flatten(self.rig)
                    ov.update({k: _subst(v, x) for k, v in sw.get("set", {}).items()})
                    if tiny:
                        ov.update(_flatten(self.tiny.get("rig", {})))
                    n_tr = int(ov.get("target.translations", protocol.N_TRANSLATIONS))
                    sup = {k: _subst(v, x) for k, v in sw.get("supplied", {}).items()}
                    out.append(SweepPoint(index, sw["name"], sw["param"], float(x), ov, n_tr,
                                          float(s), bool(sw.get("analytic_only", False)), sup))
                index += 1      # index counts skipped points too: tiny seeds = full seeds
        return out

    def identity(self) -> dict:
        """What fixes the results (everything but --trials and the executor)."""
        return {"name": self.name, "seed": self.seed, "rig": self.rig,
                "sweeps": [dict(s) for s in self.sweeps], "tiny": self.tiny,
                "vary_render_seed": self.vary_render_seed}


def apply_supplied(illumination, supplied: dict):
    """The Illumination the correction is told: ``illumination`` (the rig's) changed by a
    point's ``supplied`` overrides (:data:`SUPPLIED_KEYS`, values already substituted).

    Parameters
    ----------
    illumination : calib.lasers.Illumination
        What the rig that renders really has.
    supplied : dict
        ``laser_dx_mm``/``laser_dy_mm`` (mm, added to each laser's X_w/Y_w position),
        ``laser_offset_mm`` (mm, replaces each sheet's offset), ``rod_diameter_delta_mm``
        (mm, added). A per-laser key is a number (every laser) or one per laser.

    Raises
    ------
    InputError
        A list whose length is not the number of lasers, or a result that
        :class:`calib.lasers.Illumination` refuses (a rod diameter <= 0, say).
    """
    n = len(illumination.lasers)

    def per_laser(key):
        v = supplied.get(key, None)
        if v is None:
            return [None] * n
        v = v if isinstance(v, list) else [v] * n
        if len(v) != n:
            raise InputError(f"supplied.{key}: {len(v)} entries for {n} lasers")
        return [float(e) for e in v]

    dx, dy, off = per_laser("laser_dx_mm"), per_laser("laser_dy_mm"), per_laser("laser_offset_mm")
    lasers = []
    for las, a, b, o in zip(illumination.lasers, dx, dy, off):
        x, y, z = las.position_mm
        lasers.append(replace(las, position_mm=(x + (a or 0.0), y + (b or 0.0), z),
                              offset_mm=las.offset_mm if o is None else o))
    d = illumination.rod_diameter_mm + float(supplied.get("rod_diameter_delta_mm", 0.0))
    return replace(illumination, lasers=tuple(lasers), rod_diameter_mm=d)


def _check_supplied(table, where: str) -> None:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: supplied must be a table of {', '.join(SUPPLIED_KEYS)}")
    for key, v in table.items():
        if key not in SUPPLIED_KEYS:
            raise ConfigError(f"{where}: supplied.{key}: unknown key; known: "
                              f"{', '.join(sorted(SUPPLIED_KEYS))}")
        vals = v if isinstance(v, list) and SUPPLIED_KEYS[key] == "per_laser" else [v]
        if not vals or not all(e == "$x" or (isinstance(e, int | float) and not isinstance(
                e, bool) and math.isfinite(e)) for e in vals):
            kind = "a finite number or \"$x\"" + (", or a list of those (one per laser)"
                                                   if SUPPLIED_KEYS[key] == "per_laser" else "")
            raise ConfigError(f"{where}: supplied.{key} = {v!r}: must be {kind}")


def _subst(v, x):
    if isinstance(v, str) and v == "$x":
        return x
    if isinstance(v, list):
        return [_subst(e, x) for e in v]
    return v


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = copy.deepcopy(v)
    return out


def _check_keys(table: dict, allowed: set, required: tuple, where: str) -> None:
    """Raise ConfigError for a key of ``table`` not in ``allowed``, then for a missing one."""
    unknown = set(table) - allowed
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
    for key in required:
        if key not in table:
            raise ConfigError(f"{where}: missing key {key!r}")


def load_config(path) -> SweepConfig:
    """Read and check a sweep config.

    Raises
    ------
    ConfigError
        Unreadable or malformed TOML, unknown or missing keys, bad values.
    """
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ConfigError(f"config {str(p)!r}: cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config {str(p)!r}: malformed TOML: {exc}") from None
    where = f"config {p.name}"
    _check_keys(raw, _TOP_KEYS, ("name", "seed", "sweep"), where)
    if not isinstance(raw["seed"], int) or isinstance(raw["seed"], bool) or raw["seed"] < 0:
        raise ConfigError(f"{where}: seed must be a non-negative integer")
    sweeps = raw["sweep"] if isinstance(raw["sweep"], list) else [raw["sweep"]]
    names = set()
    for i, sw in enumerate(sweeps):
        w = f"{where}: sweep[{i}]"
        if not isinstance(sw, dict):
            raise ConfigError(f"{w}: must be a table")
        _check_keys(sw, _SWEEP_KEYS, ("name", "param", "values"), w)
        if sw["param"] in RESERVED:
            raise ConfigError(f"{w}: param {sw['param']!r} is a reserved results column")
        if sw["name"] in names:
            raise ConfigError(f"{w}: duplicate sweep name {sw['name']!r}")
        names.add(sw["name"])
        vals = sw["values"]
        if not isinstance(vals, list) or not vals or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in vals):
            raise ConfigError(f"{w}: values must be a non-empty list of finite numbers")
        sig = sw.get("analytic_sigma_px", protocol.SIGMA_PX)
        if isinstance(sig, list) and len(sig) != len(vals):
            raise ConfigError(f"{w}: analytic_sigma_px has {len(sig)} entries, values "
                              f"{len(vals)}")
        sigs = sig if isinstance(sig, list) else [sig]
        if not all(s == "$x" or (isinstance(s, int | float) and s >= 0) for s in sigs):
            raise ConfigError(f"{w}: analytic_sigma_px must be numbers >= 0 or \"$x\"")
        if not isinstance(sw.get("set", {}), dict):
            raise ConfigError(f"{w}: set must be a table of rig keys")
        for key, v in _flatten(sw.get("set", {})).items():
            for e in v if isinstance(v, list) else [v]:
                if isinstance(e, str) and e.startswith("$") and e != "$x":
                    raise ConfigError(f"{w}: set.{key} = {e!r}: unknown placeholder; "
                                      "the swept value is \"$x\"")
        if "supplied" in sw:
            _check_supplied(sw["supplied"], w)
            if sw.get("analytic_only", False):
                raise ConfigError(f"{w}: supplied needs rendered data (analytic_only is true)")
    vary = raw.get("vary_render_seed", True)
    if not isinstance(vary, bool):
        raise ConfigError(f"{where}: vary_render_seed must be true or false")
    trials = raw.get("trials", 8)
    lim = LIMITS["trials"]
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ConfigError(f"{where}: trials must be an integer >= 1")
    if trials > lim.hi:
        raise ConfigError(f"{where}: trials must be <= {lim.hi} ({lim.why}), got {trials}")
    spp = raw.get("spp")
    if spp is not None and (isinstance(spp, bool) or not isinstance(spp, int)
                            or not LIMITS["spp"].lo <= spp <= LIMITS["spp"].hi):
        raise ConfigError(f"{where}: spp must be an integer in 1..{LIMITS['spp'].hi} "
                          f"({LIMITS['spp'].why}), got {spp!r}")
    cfg = SweepConfig(path=str(p), name=str(raw["name"]), seed=int(raw["seed"]),
                      trials=trials, spp=spp, rig=raw.get("rig", {}),
                      sweeps=tuple(sweeps), tiny=raw.get("tiny", {}),
                      description=str(raw.get("description", "")), vary_render_seed=vary)
    json.dumps(cfg.identity())      # must be JSON-able for the sweep manifest
    return cfg


#: The version-controlled configs.
CONFIG_DIR = Path(__file__).resolve().parent
CONFIGS = ("noise", "misalignment", "translations", "rod_diameter", "sensitivity")


def config_paths() -> list[Path]:
    """Paths of the version-controlled sweep configs."""
    return [CONFIG_DIR / f"{n}.toml" for n in CONFIGS]
