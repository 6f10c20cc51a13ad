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
"""

from __future__ import annotations

import copy
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from calib.errors import InputError

from . import protocol

_TOP_KEYS = {"name", "description", "seed", "trials", "spp", "rig", "sweep", "tiny"}
_SWEEP_KEYS = {"name", "param", "values", "paper", "analytic_sigma_px", "x_axis", "set", "label",
               "analytic_only"}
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
    """

    index: int
    sweep: str
    param: str
    x: float
    overrides: dict
    n_translations: int
    analytic_sigma_px: float
    analytic_only: bool = False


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
                    out.append(SweepPoint(index, sw["name"], sw["param"], float(x), ov, n_tr,
                                          float(s), bool(sw.get("analytic_only", False))))
                index += 1      # index counts skipped points too: tiny seeds = full seeds
        return out

    def identity(self) -> dict:
        """What fixes the results (everything but --trials and the executor)."""
        return {"name": self.name, "seed": self.seed, "rig": self.rig,
                "sweeps": [dict(s) for s in self.sweeps], "tiny": self.tiny}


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
    trials = raw.get("trials", 8)
    if not isinstance(trials, int) or trials < 1:
        raise ConfigError(f"{where}: trials must be an integer >= 1")
    cfg = SweepConfig(path=str(p), name=str(raw["name"]), seed=int(raw["seed"]),
                      trials=trials, spp=raw.get("spp"), rig=raw.get("rig", {}),
                      sweeps=tuple(sweeps), tiny=raw.get("tiny", {}),
                      description=str(raw.get("description", "")))
    json.dumps(cfg.identity())      # must be JSON-able for the sweep manifest
    return cfg


#: The version-controlled configs (issue #4 item 2).
CONFIG_DIR = Path(__file__).resolve().parent
CONFIGS = ("noise", "misalignment", "translations", "rod_diameter")


def config_paths() -> list[Path]:
    """Paths of the version-controlled sweep configs."""
    return [CONFIG_DIR / f"{n}.toml" for n in CONFIGS]
