"""Sub-pixel centre of one spot: centroid, parabola or a pixel-integrated Gaussian fit.

SYNOPSIS::

    from calib.centre_estimators import estimate_centre
    u_px = estimate_centre(y_dn, x_px, "gaussian")          # window samples and their pixels

The estimators the detector (:func:`calib.detect.detect_line`) and the bias model
(:mod:`calib.rod_bias`) run on a spot's window; their biases are described in
``docs/detection.md``, the pixel convention in ``docs/conventions.md``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import special

from .errors import InputError
from .lm import least_squares_lm

#: The centre estimators, by name.
ESTIMATORS = ("centroid", "gaussian", "parabola")


def _pixel_gauss(x, A, c, s, b):
    # Gaussian of area A, centre c, sigma s integrated over pixels [x - 0.5, x + 0.5], plus b
    r2 = math.sqrt(2.0) * s
    return 0.5 * A * (special.erf((x + 0.5 - c) / r2) - special.erf((x - 0.5 - c) / r2)) + b


def _pixel_gauss_jac(x, A, c, s, b):
    hi, lo = (x + 0.5 - c) / s, (x - 0.5 - c) / s
    g_hi, g_lo = np.exp(-0.5 * hi * hi), np.exp(-0.5 * lo * lo)
    k = 1.0 / math.sqrt(2.0 * math.pi)
    J = np.empty((x.size, 4))
    J[:, 0] = 0.5 * (special.erf(hi / math.sqrt(2)) - special.erf(lo / math.sqrt(2)))
    J[:, 1] = -A * k * (g_hi - g_lo) / s
    J[:, 2] = -A * k * (g_hi * hi - g_lo * lo) / s
    J[:, 3] = 1.0
    return J


def estimate_centre(y, x, estimator: str = "centroid", i_peak: int | None = None) -> float:
    """Sub-pixel centre of one background-subtracted spot.

    Parameters
    ----------
    y : ndarray, shape (n,)
        Background-subtracted values over the spot's window, DN.
    x : ndarray, shape (n,)
        Their pixel indices (pixel convention of ``docs/conventions.md``).
    estimator : {"centroid", "gaussian", "parabola"}
        ``centroid``: first moment of ``y`` over the window. ``gaussian``: least-squares
        fit of a pixel-integrated Gaussian plus a constant (exact for such a spot; the
        centroid where the fit fails, see :func:`estimate_centre_with_fallback`).
        ``parabola``: 3-point Gaussian interpolation (parabola through log values; plain
        values if one is not positive) around the highest sample.
    i_peak : int, optional
        Index into ``y`` of the maximum (default: argmax).
    """
    return estimate_centre_with_fallback(y, x, estimator, i_peak)[0]


def estimate_centre_with_fallback(y, x, estimator: str = "centroid",
                                  i_peak: int | None = None) -> tuple[float, bool]:
    """:func:`estimate_centre` and whether it fell back to the centroid.

    Returns ``(u_px, fell_back)``: the centre, px, and True when ``estimator`` is
    ``"gaussian"`` and the fit could not be used (fewer than 5 samples, a singular or
    failed fit, a centre outside the window or a non-positive area): ``u_px`` is then
    the centroid.
    """
    y = np.asarray(y, dtype=float)
    x = np.asarray(x, dtype=float)
    k = int(np.argmax(y)) if i_peak is None else int(i_peak)
    if estimator in ("centroid", "parabola"):
        return (_centroid if estimator == "centroid" else _parabola)(y, x, k), False
    if estimator == "gaussian":
        c0 = _centroid(y, x, k)
        c = _gaussian_fit(y, x, c0)
        return (c0, True) if c is None else (c, False)
    raise InputError(f"unknown estimator {estimator!r}; choose one of {', '.join(ESTIMATORS)}")


def _centroid(y, x, k) -> float:
    s = y.sum()
    return float((x * y).sum() / s) if s > 0 else float(x[k])


def _parabola(y, x, k) -> float:
    if k == 0 or k == y.size - 1:
        return float(x[k])
    a, b, c = y[k - 1], y[k], y[k + 1]
    if min(a, b, c) > 0:
        a, b, c = math.log(a), math.log(b), math.log(c)
    den = a - 2 * b + c
    return float(x[k] + (0.5 * (a - c) / den if den < 0 else 0.0))


def _gaussian_fit(y, x, c0: float) -> float | None:
    # centre of the pixel-integrated Gaussian fit started at the centroid c0; None: no fit
    w = np.clip(y, 0, None)
    s0 = math.sqrt(max((w * (x - c0) ** 2).sum() / max(w.sum(), 1e-300) - 1 / 12, 0.09))
    p0 = [max(y.sum(), 1e-300), c0, s0, 0.0]
    if y.size < 5:
        return None
    try:
        res = least_squares_lm(lambda q: _pixel_gauss(x, *q) - y, p0,
                               lambda q: _pixel_gauss_jac(x, *q),
                               xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=200)
    except (ValueError, np.linalg.LinAlgError):
        return None
    c = float(res.x[1])
    return c if (res.success and x[0] <= c <= x[-1] and res.x[0] > 0) else None


__all__ = ["ESTIMATORS", "estimate_centre", "estimate_centre_with_fallback"]
