"""Reading a rig TOML: parse, deep-merge over the defaults, typed checks of values.

The generic half of :mod:`calib.rig`: nothing here knows the rig's sections.
:mod:`calib.rig` builds its value objects with these and is the public API
(``load_rig``). Every check raises :class:`calib.errors.RigError` naming the
key, e.g. ``rig: sensor.spp must be >= 1, got 0``.

Merge rules: tables merge key by key, ``[[cameras]]`` and ``[[lasers]]`` merge
element-wise by ``id`` (lasers without ``id`` by position), other arrays and
scalars are replaced whole; a key the base lacks is an error, and so are two entries
with the same ``id``.
"""

from __future__ import annotations

import copy
import json
import math
import tomllib
from pathlib import Path

from .errors import RigError

__all__ = ["RIG_SECTIONS", "read_toml", "read_rig_source", "expand_dotted", "merge",
           "merge_by_id", "number", "vector", "check_keys"]


def read_toml(path) -> dict:
    """Parse the TOML file ``path``; unreadable or malformed files raise RigError."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise RigError(f"rig file {str(path)!r}: cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RigError(f"rig file {str(path)!r}: malformed TOML: {exc}") from None


#: The sections of a rig table (the TOML file's top-level tables).
RIG_SECTIONS = ("cameras", "target", "plate", "lasers", "sensor", "misalignment", "optics",
                "tolerances")


def _read_json(p: Path, path) -> object:
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RigError(f"rig {str(path)!r}: cannot read {p.name}: "
                       f"{exc.strerror or exc}") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise RigError(f"rig {str(path)!r}: {p.name} is not valid JSON: "
                       f"{str(exc).splitlines()[0]}") from None


def read_rig_source(path) -> dict:
    """The user's rig table from ``path``: a rig TOML, a rig table in JSON, or a render's rig.

    A render folder, its ``manifest.json`` or its ``rig.json`` (which holds only the
    cameras) give the rig of the folder's ``manifest.json`` as its user knows it: its
    ``known_rig`` table (the design cameras, the lasers, rod diameter and PSF as the user
    measured them, the stated ``[tolerances]``), or, in a manifest without one, its ``rig``
    (the resolved rig the render was made with; the same table when every tolerance is
    zero). Nothing else of the manifest is read. Raises RigError naming the file.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "manifest.json"
    if p.suffix.lower() != ".json":
        return read_toml(p)
    doc = _read_json(p, path)
    if isinstance(doc, dict) and isinstance(doc.get("rig"), dict):   # a render's manifest
        if "known_rig" not in doc:
            return doc["rig"]
        if not isinstance(doc["known_rig"], dict):
            raise RigError(f"rig {str(path)!r}: {p.name}: known_rig must be a rig table, got "
                           f"{type(doc['known_rig']).__name__}")
        return doc["known_rig"]                             # the rig as its user knows it
    if isinstance(doc, dict) and doc and set(doc) <= set(RIG_SECTIONS):
        return doc                                          # a rig table written as JSON
    manifest = p.with_name("manifest.json")
    if p.name != "manifest.json" and manifest.is_file():    # rig.json: its manifest's rig
        return read_rig_source(manifest)
    raise RigError(f"rig {str(path)!r}: no rig in it (neither a rig table nor a linescan "
                   "render manifest, and no manifest.json beside it)")


def expand_dotted(overrides: dict) -> dict:
    """Nest dotted top-level keys: ``{"sensor.seed": 3}`` -> ``{"sensor": {"seed": 3}}``."""
    if not isinstance(overrides, dict):
        raise RigError(f"rig overrides must be a dict, got {type(overrides).__name__}")
    out: dict = {}
    for key, value in overrides.items():
        parts = str(key).split(".")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise RigError(f"rig overrides: key {key!r} conflicts with another override")
        node[parts[-1]] = copy.deepcopy(value)
    return out


def merge(base, user, where: str):
    """Deep-merge ``user`` over ``base`` (``where``: dotted key, for messages); unknown keys and
    wrong shapes raise RigError."""
    if isinstance(base, dict):
        if not isinstance(user, dict):
            raise RigError(f"rig: {where or 'rig'} must be a table, got {user!r}")
        out = dict(base)
        for key, value in user.items():
            name = f"{where}.{key}" if where else str(key)
            if key not in base:
                raise RigError(f"rig: unknown key {name!r}")
            out[key] = merge(base[key], value, name)
        if where == "target" and isinstance(user.get("placement"), list) \
                and "translations" not in user:
            out["translations"] = len(user["placement"])   # a list alone: all of it
        return out
    if where in ("cameras", "lasers"):
        return merge_by_id(base, user, where)
    return copy.deepcopy(user)         # scalars and arrays are replaced whole; checked later


def merge_by_id(base: list, user, where: str) -> list:
    """Merge an array of tables element-wise by ``id`` (lasers without ``id``: by position)."""
    if not isinstance(user, list) or not all(isinstance(e, dict) for e in user):
        raise RigError(f"rig: {where} must be an array of tables ([[{where}]])")
    out = [dict(e) for e in base]
    ids = [e["id"] for e in base]
    seen = set()
    for pos, elem in enumerate(user):
        if "id" in elem:
            if repr(elem["id"]) in seen:
                raise RigError(f"rig: two [[{where}]] entries with id = {elem['id']!r}")
            seen.add(repr(elem["id"]))
            if elem["id"] not in ids:
                raise RigError(f"rig: {where}.id = {elem['id']!r} is not one of {ids}")
            i = ids.index(elem["id"])
        elif where == "lasers" and pos < len(out):
            i = pos
        else:
            raise RigError(f"rig: every [[{where}]] entry needs an id (entry {pos + 1})")
        out[i] = merge(base[i], elem, f"{where}[{ids[i]}]")
    return out


def number(d: dict, key: str, where: str, *, integer=False, lo=None, hi=None,
         lo_open=False, hi_open=False) -> float | int:
    """``d[key]`` checked as a finite number (``integer``: an int) within ``lo``..``hi``
    (``*_open``: bound excluded); ``where`` names the table in the message."""
    v = d[key]
    name = f"{where}.{key}"
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise RigError(f"rig: {name} must be {'an integer' if integer else 'a number'}, got {v!r}")
    if integer and not isinstance(v, int):
        raise RigError(f"rig: {name} must be an integer, got {v!r}")
    if not math.isfinite(v):
        raise RigError(f"rig: {name} must be finite, got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise RigError(f"rig: {name} must be {'>' if lo_open else '>='} {lo}, got {v!r}")
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise RigError(f"rig: {name} must be {'<' if hi_open else '<='} {hi}, got {v!r}")
    return int(v) if integer else float(v)


def vector(d: dict, key: str, where: str, n: int, **limits) -> tuple:
    """``d[key]`` checked as an array of ``n`` numbers, each as :func:`number` with ``limits``."""
    v = d[key]
    name = f"{where}.{key}"
    if not isinstance(v, list | tuple) or len(v) != n:
        raise RigError(f"rig: {name} must be an array of {n} numbers, got {v!r}")
    return tuple(number({key: e}, key, where, **limits) for e in v)


def check_keys(d, expected, where: str):
    """``d`` is a table with exactly the keys ``expected`` (unknown key reported first)."""
    if not isinstance(d, dict):
        raise RigError(f"rig: {where} must be a table")
    missing = [k for k in expected if k not in d]
    unknown = [k for k in d if k not in expected]
    if unknown:
        raise RigError(f"rig: unknown key {where}.{unknown[0]!r}")
    if missing:
        raise RigError(f"rig: missing key {where}.{missing[0]}")
