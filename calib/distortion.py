"""1-D lens distortion of a line-scan camera (Eq. 5–7).

The model acts on the undistorted normalised coordinate x̃ = X_c / Z_c::

    x̃' = x̃ + k0 x̃² + k1 x̃³ + k2 x̃⁵                                  (Eq. 7)

Following Kornia, the model is a triplet: :func:`distort`, :func:`undistort`
and the derivatives :func:`d_distort_dx` / :func:`d_distort_dk`. These are Eq. 7
written out (Horner form, exact rounding that the numba kernels of
:mod:`calib.refine` repeat); Eq. 7 as a general lens polynomial, its monotonic
interval and its inverse over a sensor are :mod:`calib.lens` (coefficients
:func:`calib.lens.eq7_coeffs`). Units and signs: see ``docs/conventions.md``.
"""

from __future__ import annotations

import numpy as np

from . import lens
from .errors import DistortionNotInvertibleError

#: Newton tolerance on x̃ (normalised units).
UNDISTORT_TOL = 1e-12
#: Iterations of the bracketed Newton of :func:`undistort` (it halves the bracket at worst).
MAX_ITER = 60


def distort(x, k):
    """Distorted normalised coordinate x̃' from undistorted x̃ (Eq. 7).

    Parameters
    ----------
    x : array-like, shape (...)
        Undistorted normalised coordinate x̃ (dimensionless).
    k : sequence of 3 floats
        ``(k0, k1, k2)``.

    Returns
    -------
    ndarray, shape (...)
    """
    x = np.asarray(x, dtype=float)
    k0, k1, k2 = k
    x2 = x * x
    return x + x2 * (k0 + x * (k1 + k2 * x2))


def d_distort_dx(x, k):
    """dx̃'/dx̃ of Eq. 7: ``1 + 2 k0 x + 3 k1 x² + 5 k2 x⁴``, shape of ``x``."""
    x = np.asarray(x, dtype=float)
    k0, k1, k2 = k
    x2 = x * x
    return 1.0 + x * (2.0 * k0 + x * (3.0 * k1 + 5.0 * k2 * x2))


def d_distort_dk(x):
    """dx̃'/d(k0, k1, k2) of Eq. 7, shape ``x.shape + (3,)``: ``[x², x³, x⁵]``."""
    x = np.asarray(x, dtype=float)
    x2 = x * x
    x3 = x2 * x
    return np.stack([x2, x3, x3 * x2], axis=-1)


def check_invertible(k, xd_lo, xd_hi):
    """Raise unless Eq. 7 is invertible for distorted coordinates in ``[xd_lo, xd_hi]``.

    Parameters
    ----------
    k : sequence of 3 floats
        ``(k0, k1, k2)``.
    xd_lo, xd_hi : float
        Range of distorted normalised coordinates x̃' that must be inverted (for
        a camera: the sensor edges, ``(-0.5 - u0) / alpha`` and
        ``(width - 0.5 - u0) / alpha``).

    Returns
    -------
    (x_lo, x_hi) : tuple of float
        The monotonic interval of Eq. 7 (:func:`calib.lens.monotonic_interval`).

    Raises
    ------
    DistortionNotInvertibleError
        If dx̃'/dx̃ ≤ 0 somewhere that maps inside ``[xd_lo, xd_hi]``.
    """
    x_lo, x_hi = lens.monotonic_interval(lens.eq7_coeffs(k))
    img_lo = float(distort(x_lo, k)) if np.isfinite(x_lo) else -np.inf
    img_hi = float(distort(x_hi, k)) if np.isfinite(x_hi) else np.inf
    if not (img_lo < xd_lo and xd_hi < img_hi):
        raise DistortionNotInvertibleError(
            f"distortion k=({k[0]:.6g}, {k[1]:.6g}, {k[2]:.6g}) is not invertible over the "
            f"field of view: dx'/dx <= 0 at x={x_lo if img_lo >= xd_lo else x_hi:.4g} "
            f"(distorted range [{xd_lo:.4g}, {xd_hi:.4g}], invertible range "
            f"[{img_lo:.4g}, {img_hi:.4g}])"
        )
    return x_lo, x_hi


def undistort(xd, k, *, bounds=None):
    """Undistorted x̃ from distorted x̃' by inverting Eq. 7 (vectorised Newton).

    Newton steps are safeguarded by bisection inside the monotonic interval, so
    the iteration converges for every x̃' in the image of that interval;
    convergence is to ``|Δx̃| ≤ 1e-12``.

    Parameters
    ----------
    xd : array-like, shape (...)
        Distorted normalised coordinate x̃'.
    k : sequence of 3 floats
        ``(k0, k1, k2)``.
    bounds : (float, float), optional
        Monotonic interval, as returned by :func:`calib.lens.monotonic_interval`
        (computed if not given).

    Returns
    -------
    ndarray, shape (...)
        x̃; NaN where x̃' is NaN or outside the image of the monotonic interval.
    """
    xd = np.asarray(xd, dtype=float)
    k = tuple(float(v) for v in k)
    if k == (0.0, 0.0, 0.0):
        return xd.copy()
    x_lo, x_hi = lens.monotonic_interval(lens.eq7_coeffs(k)) if bounds is None else bounds
    # Finite bracket: the monotonic interval, cut to a generous multiple of |x'| so that
    # far-away bounds (a negligible k2 puts them at ~1e14) cannot overflow x^5.
    span = 4.0 * np.abs(xd) + 1.0
    lo = np.maximum(x_lo, -span)
    hi = np.minimum(x_hi, span)
    outside = ~((distort(lo, k) <= xd) & (xd <= distort(hi, k)))
    x = np.clip(xd, lo, hi)
    for _ in range(MAX_ITER):
        f = distort(x, k) - xd
        # keep the bracket: f is increasing on [lo, hi]
        hi = np.where(f > 0, x, hi)
        lo = np.where(f <= 0, x, lo)
        step = f / d_distort_dx(x, k)
        x_new = x - step
        bad = ~((x_new > lo) & (x_new < hi))
        x_new = np.where(bad, 0.5 * (lo + hi), x_new)
        done = np.abs(x_new - x) <= UNDISTORT_TOL
        x = x_new
        if np.all(done | outside | np.isnan(xd)):
            break
    # one last Newton polish from the converged value
    x = x - (distort(x, k) - xd) / d_distort_dx(x, k)
    return np.where(outside | np.isnan(xd), np.nan, x)
