"""Immutable values: read-only arrays and mappings, and their plain copies.

Camera parameters, models and fit information are values that nobody changes in
place; these three helpers make that true for numpy arrays and nested dicts.
"""

from __future__ import annotations

import types

import numpy as np

__all__ = ["readonly", "freeze", "thaw"]


def readonly(a, dtype=float) -> np.ndarray:
    """A read-only copy of ``a`` as an array of ``dtype`` (None: keep ``a``'s dtype)."""
    a = np.array(a, dtype=dtype)
    a.flags.writeable = False
    return a


def freeze(d) -> types.MappingProxyType:
    """A read-only view of a (nested) dict; nested dicts are frozen too."""
    return types.MappingProxyType({k: freeze(v) if isinstance(v, dict) else v
                                   for k, v in dict(d).items()})


def thaw(m) -> dict:
    """A plain (nested) dict of a read-only mapping such as ``StereoModel.fit_info``."""
    return {k: thaw(v) if isinstance(v, types.MappingProxyType | dict) else v
            for k, v in m.items()}
