"""A pixel's response to the light of a point on the rods: its box convolved with the PSF.

SYNOPSIS::

    from calib.pixel_response import pixel_kernel, pixel_taps
    pixel_kernel(x_px, 0.8)                         # response at offsets x_px from its centre
    start, idx, vals = pixel_taps(v_px, w, 0.8)     # each sample's share of its pixels

The bias model (:mod:`calib.rod_bias`) spreads the radiance-weighted surface samples of
:func:`calib.rod_radiance.surface_samples` over the sensor's pixels with these: a pixel
integrates the image of the line over ``[-1/2, 1/2]`` px about its centre (the pixel
convention of ``docs/conventions.md``), blurred by a Gaussian PSF of ``psf_sigma_px``
(``[sensor] psf_sigma_px``, ``docs/rig.md``).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy import special

from .numba_cache import readonly
from .special_kernels import ERF_ONE_AT, erf

__all__ = ["pixel_kernel", "pixel_taps"]


def pixel_kernel(x_px, sigma_px: float):
    """Response of a pixel to a unit impulse at offset ``x_px`` from its centre: the box
    ``[-1/2, 1/2]`` convolved with a Gaussian PSF of ``sigma_px`` (a box when 0)."""
    x = np.asarray(x_px, float)
    if sigma_px <= 0:
        return ((x >= -0.5) & (x < 0.5)).astype(float)
    s = math.sqrt(2.0) * sigma_px
    return 0.5 * (special.erf((x + 0.5) / s) - special.erf((x - 0.5) / s))


def pixel_taps(v_px, w, psf_sigma_px: float):
    """Each sample's share of the pixels around it: the samples at ``v_px`` (K,), px, of
    weights ``w`` (K,) spread by :func:`pixel_kernel` over the pixels within
    ``6 psf_sigma_px + 1`` of their nearest one.

    Returns
    -------
    start : ndarray of int (K,)
        The first pixel of each sample's taps.
    idx : ndarray of int (K, T)
        The pixels.
    vals : ndarray (K, T)
        ``w * pixel_kernel(idx - v_px)``, with each pixel edge's erf computed once (a
        pixel's upper edge is the next one's lower edge): equal to the definition to
        rounding (``tests/test_bias_speed.py``), and bit for bit to the numpy expression
        it replaced (``tests/test_rod_radiance.py``).
    """
    reach = int(math.ceil(6.0 * psf_sigma_px + 1.0))   # kernel mass lost < 1e-8
    v = np.asarray(v_px, float)
    w = np.asarray(w, float)
    if psf_sigma_px <= 0:
        base = np.rint(v).astype(int)
        idx = base[:, None] + np.arange(-reach, reach + 1)[None, :]
        return base - reach, idx, w[:, None] * pixel_kernel(idx - v[:, None], psf_sigma_px)
    K, T = v.size, 2 * reach + 1
    idx, vals = np.empty((K, T), np.int64), np.empty((K, T))
    _taps_kernel(readonly(np.ascontiguousarray(v)), readonly(np.ascontiguousarray(w)), reach,
                 math.sqrt(2.0) * psf_sigma_px, ERF_ONE_AT, idx, vals)
    return idx[:, 0].copy(), idx, vals


@numba.njit(cache=True)
def _taps_kernel(v, w, reach, s, one_at, idx, vals):
    # per sample k: its nearest pixel b = rint(v), the T + 1 pixel edges b + m - 1/2
    # (m = -reach ... reach + 1) as (edge - v) / s, each edge's erf once (a pixel's upper
    # edge is the next one's lower edge; +-1 from |x| >= one_at on: scipy's value there,
    # calib.special_kernels.ERF_ONE_AT), then 0.5 (erf(upper) - erf(lower)) w: the numpy
    # expression's operations in its order, element for element (three loops: faster
    # than one around the erf call)
    T = 2 * reach + 1
    e = np.empty(T + 1)
    for k in range(v.size):
        b, vk, wk = np.rint(v[k]), v[k], w[k]
        for j in range(T + 1):
            e[j] = (b + (j - reach - 0.5) - vk) / s
        for j in range(T + 1):
            x = e[j]
            e[j] = (1.0 if x > 0.0 else -1.0) if abs(x) >= one_at else erf(x)
        first = np.int64(b) - reach
        for j in range(T):
            vals[k, j] = (e[j + 1] - e[j]) * 0.5 * wk
            idx[k, j] = first + j
