"""1-D lens distortion of a line-scan camera (Eq. 5–7).

The model acts on the undistorted normalised coordinate x̃ = X_c / Z_c::

    x̃' = x̃ + k0 x̃² + k1 x̃³ + k2 x̃⁵                                  (Eq. 7)

Following Kornia, the model is a triplet: :func:`distort`, :func:`undistort`
and the derivatives :func:`d_distort_dx` / :func:`d_distort_dk`. These are Eq. 7
written out (Horner form, exact rounding that the numba kernels of
:mod:`calib.refine` repeat); Eq. 7 as a general lens polynomial, its monotonic
interval and its inverse are :mod:`calib.lens` (coefficients
:func:`calib.lens.eq7_coeffs`), which :func:`undistort` and :func:`check_invertible`
call: the lens is inverted in one place, over one interval. Units and signs: see
``docs/conventions.md``.
"""

from __future__ import annotations

import numpy as np

from . import lens

#: Newton tolerance on x̃ (normalised units) of the one inversion (:mod:`calib.lens`).
UNDISTORT_TOL = lens.UNDISTORT_TOL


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

    :func:`calib.lens.check_invertible` of :func:`calib.lens.eq7_coeffs` ``(k)``: the
    image of :func:`calib.lens.invertible_interval` must contain the range.

    Parameters
    ----------
    k : sequence of 3 floats
        ``(k0, k1, k2)``.
    xd_lo, xd_hi : float
        Range of distorted normalised coordinates x̃' that must be inverted (for
        a camera: :meth:`calib.model.CameraParams.xd_range`, the sensor edges).

    Returns
    -------
    (x_lo, x_hi) : tuple of float
        :func:`calib.lens.invertible_interval` of Eq. 7.

    Raises
    ------
    DistortionNotInvertibleError
        If p' < MIN_SLOPE somewhere that maps inside ``[xd_lo, xd_hi]``.
    """
    return lens.check_invertible(lens.eq7_coeffs(k), xd_lo, xd_hi,
                                 f"distortion k=({k[0]:.6g}, {k[1]:.6g}, {k[2]:.6g})")


def undistort(xd, k, *, bounds=None):
    """Undistorted x̃ from distorted x̃' by inverting Eq. 7: :func:`calib.lens.invert`.

    Parameters
    ----------
    xd : array-like, shape (...)
        Distorted normalised coordinate x̃'.
    k : sequence of 3 floats
        ``(k0, k1, k2)``.
    bounds : (float, float), optional
        Narrows :func:`calib.lens.invertible_interval`.

    Returns
    -------
    ndarray, shape (...)
        x̃ to ``|Δx̃| ≤ 1e-12``; NaN where x̃' is NaN or outside the image of the
        invertible interval.
    """
    return lens.invert(lens.eq7_coeffs(k), xd, bounds)
