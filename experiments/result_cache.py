"""Cached results of the deterministic steps of ``linescan reproduce``, beside the renders.

SYNOPSIS::

    from experiments import result_cache
    rows, points = result_cache.cached("evaluated-trial", {"rig": rig.to_dict(), "trial": 3},
                                       lambda: trial.evaluate(d, cams)[:2],
                                       encode=result_cache.encode_trial,
                                       decode=result_cache.decode_trial)

A step whose output is a function of its inputs and of the code alone (a rendered trial's
evaluation: :func:`experiments.trial_pool.evaluated_trial`; the analytic reference of
:func:`experiments.corrected_accuracy.analytic_reference`) is stored in the render cache
(:class:`sim.cache.RenderCache`, ``$LINESCAN_CACHE`` or ``~/.cache/linescan``) as JSON text
(a uint8 array, checksummed like every entry), under a key of its inputs and of
:func:`experiments.rendered.source_version`: every module of ``calib``, ``sim`` and
``experiments`` and the numerical libraries' versions, so that any edit of the code
computes it again. A second run of the same command then reads what the first computed.

JSON, not pickle: floats are written with ``repr`` and read back to the same bits (NaN
and ±inf included); a table keeps its columns, their order and dtypes
(:func:`frame_to_json`). An entry that does not decode is computed again.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd

from .rendered import source_version


def frame_to_json(df: pd.DataFrame) -> dict:
    """A table as ``{"columns", "dtypes", "data"}`` (column lists of Python scalars); the
    index is not kept (:func:`frame_from_json` gives the default one, 0..n−1: the tables
    cached here have it)."""
    return {"columns": [str(c) for c in df.columns],
            "dtypes": [str(t) for t in df.dtypes],
            "data": [df[c].tolist() for c in df.columns]}


def frame_from_json(obj: dict) -> pd.DataFrame:
    """Inverse of :func:`frame_to_json`: the same columns, dtypes and values."""
    return pd.DataFrame({c: pd.Series(v, dtype=t) for c, t, v in
                         zip(obj["columns"], obj["dtypes"], obj["data"])},
                        columns=obj["columns"])


def encode_trial(value) -> dict:
    """``(rows, points)`` of :func:`experiments.trial.evaluate` (rows: a list of dicts of
    Python scalars) as JSON-able."""
    rows, points = value
    return {"rows": rows, "points": frame_to_json(points)}


def decode_trial(obj: dict):
    """Inverse of :func:`encode_trial`."""
    return obj["rows"], frame_from_json(obj["points"])


def cached(kind: str, parts: dict, compute, encode=frame_to_json, decode=frame_from_json,
           cache=None):
    """``compute()``, or what an earlier call with the same ``kind``, ``parts`` and code
    stored.

    Parameters
    ----------
    kind : str
        What the step is (part of the key).
    parts : dict
        Everything else its result depends on (JSON-able, arrays allowed: the render cache's
        key rules, :meth:`sim.cache.RenderCache.key`).
    compute : callable
        The step, no arguments.
    encode, decode : callable
        Result → JSON-able and back, exactly (default: a table).
    cache : sim.cache.RenderCache, optional
        Default ``RenderCache()``.
    """
    from sim.cache import RenderCache

    cache = RenderCache() if cache is None else cache
    key = cache.key(kind=kind, source=source_version(), **parts)
    hit = cache.get(key)
    if hit is not None:
        try:
            return decode(json.loads(hit.tobytes().decode()))
        except (ValueError, KeyError, TypeError) as exc:
            warnings.warn(f"cached {kind} {key[:12]}… does not decode ({exc}); computing it "
                          "again", stacklevel=2)
    value = compute()
    text = json.dumps(encode(value), allow_nan=True)
    cache.put(key, np.frombuffer(text.encode(), dtype=np.uint8), what=f"{kind} (JSON)")
    return value


__all__ = ["cached", "frame_to_json", "frame_from_json", "encode_trial", "decode_trial"]
