"""The lens polynomial evaluated as numpy's ``polyval`` rounds it, where numpy is slow.

SYNOPSIS::

    from calib import horner
    p = horner.horner(c, x)                         # p(x) for a float x, c a tuple of floats
    dp = horner.horner(horner.derivative_coeffs(c), x)          # p'(x), as polyder + polyval
    x = horner.invert_bisect(c, xd, lo, hi)         # p(x) = xd on an increasing [lo, hi]

``numpy.polynomial.polynomial.polyval(x, c)`` computes ``c[-1] + x * 0``, then
``c[i] + p * x`` down to ``c[0]``. The functions here do the same IEEE operations in the
same order, so their results are numpy's bit for bit (``tests/test_lens.py``), at a tenth
of the cost for a scalar (the root brackets of :mod:`calib.lens`, inside ``brentq``) and
compiled for the bisection that builds the inverse's table (:func:`calib.lens.inverse_setup`).
Units and the lens: :mod:`calib.lens`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .numba_cache import readonly

#: Halvings of :func:`bisect` (2⁻⁸⁰ of the bracket: below a double's step).
BISECT_STEPS = 80


def horner(c: tuple, x: float) -> float:
    """p(x) = Σ c_j x^j for a float ``x``, rounded as ``polyval`` rounds it."""
    p = c[-1] + x * 0.0
    for ci in c[-2::-1]:
        p = ci + p * x
    return p


def derivative_coeffs(c) -> tuple:
    """p' as numpy's ``polyder`` writes it, ``(j c_j for j = 1 … len(c) - 1)``, as floats."""
    return tuple(j * float(c[j]) for j in range(1, len(c)))


def invert_bisect(coeffs, xd, lo, hi):
    """Bisection + one Newton polish of p(x) = xd on the increasing ``[lo, hi]``.

    ``coeffs`` shape (6,); ``xd`` array-like (any shape); returns x̃ of its shape: the
    midpoint of :func:`bisect`, then a Newton step by ``polyval`` and ``polyder``.
    """
    xd = np.asarray(xd, dtype=float)
    c = np.asarray(coeffs, dtype=float)
    x = bisect(readonly(np.ascontiguousarray(c)), readonly(np.ascontiguousarray(xd.ravel())),
               float(lo), float(hi), BISECT_STEPS).reshape(xd.shape)
    P = np.polynomial.polynomial
    return x - (P.polyval(x, c) - xd) / P.polyval(x, P.polyder(c))


@njit(cache=True)
def bisect(c, xd, lo, hi, steps):
    """``steps`` halvings of ``[lo, hi]`` per point on ``p(mid) > xd``; the midpoints.

    ``c``: the 6 lens coefficients (read-only float64); ``xd`` (N,) read-only float64.
    Each point ends where a vectorised numpy bisection with ``polyval`` ends, bit for bit.
    The points are the inner loop, so that the Horner chains of many points overlap.
    """
    a, b = np.full(xd.size, lo), np.full(xd.size, hi)
    c0, c1, c2, c3, c4, c5 = c[0], c[1], c[2], c[3], c[4], c[5]
    for _ in range(steps):
        for i in range(xd.size):
            mid = 0.5 * (a[i] + b[i])
            p = c4 + (c5 + mid * 0.0) * mid
            p = c0 + (c1 + (c2 + (c3 + p * mid) * mid) * mid) * mid
            above = p > xd[i]
            b[i] = mid if above else b[i]
            a[i] = a[i] if above else mid
    return 0.5 * (a + b)
