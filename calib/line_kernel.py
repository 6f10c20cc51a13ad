"""The detector's :func:`calib.detect.detect_line` on one predicted line, compiled.

SYNOPSIS::

    from calib.line_kernel import line_spots
    spots = line_spots(line, group_u_px, group_px, params)   # None: the detector's call
    spots.u_px, spots.ambiguous, spots.window_lo, spots.window_hi     # (n_spots,) each

The bias model (:mod:`calib.rod_bias`) runs the detector on the line it predicts off a
glossy rod (its glints and a neighbour's tails are where the matte spot rule of
:mod:`calib.spot_rule` and the detector part). ``detect_line`` spends most of its time
outside its arithmetic (scipy's filters called one by one, a row of Python per spot, a
DataFrame); this module is the same arithmetic, operation for operation, as one numba
kernel, so that it gives the same bits (``tests/test_line_kernel.py`` compares every
column with ``detect_line``):

* the background of :func:`calib.detect.subtract_background` (the filters of
  :mod:`calib.filters_1d`): ``np.median`` of the first
  differences, ``scipy.ndimage.median_filter`` (mode "nearest"), the mask's
  ``maximum_filter1d`` and the local line's five ``scipy.ndimage.correlate1d`` (mode
  "constant"), summed as scipy's ``NI_Correlate1D`` sums a symmetric, an antisymmetric or
  a general kernel (``scipy/ndimage/src/ni_filters.c``; the three of the 0/1 mask alone
  are sums of integers, exact in any order, taken from running sums), then ``np.interp``
  (``numpy/_core/src/multiarray/compiled_base.c``: the slope ``(y1 - y0) / (x1 - x0)``
  times ``x - x0``, plus ``y0``);
* the maxima of ``_find_maxima``: ``gaussian_filter1d`` (sigma 1, mode "nearest", the
  weights of scipy's ``_gaussian_kernel1d``, :data:`GAUSS_WEIGHTS`), then
  ``scipy.signal.find_peaks``' local maxima (a plateau's middle), heights and
  prominences (``scipy/signal/_peak_finding_utils.pyx``);
* the grouping, windows, flags and FWHM of ``_group_maxima``, ``_spot_row`` and
  ``_peak_table``, with the centroid (numpy's pairwise sums, :mod:`calib.spot_rule`).

Only the centroid is compiled; a line whose spots come out of order, or whose window is
wider than numpy's pairwise block, is declined (None): the caller runs ``detect_line``.
Units: ``docs/conventions.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from .detector_params import DetectorParams
from .filters_1d import correlate, interp, interp_int, mask_moments, median, median_filter
from .numba_cache import readonly
from .spot_rule import PAIRWISE_BLOCK, median_small, pairwise_sum, peak_fwhm

__all__ = ["GAUSS_WEIGHTS", "LineSpots", "background", "line_spots"]

#: mask_snr, mask_margin_px and n_iter of :func:`calib.detect.subtract_background`'s
#: defaults, as ``detect_line`` calls it.
MASK_SNR, MASK_MARGIN_PX, N_ITER = 3.0, 5, 3
#: ``_find_maxima``'s smoothing: ``gaussian_filter1d(r, 1.0)``'s weights, computed as
#: scipy's ``_gaussian_kernel1d(1.0, 0, 4)`` computes them (and reversed, as
#: ``gaussian_filter1d`` passes them to ``correlate1d``).
_X = np.arange(-4, 5)
GAUSS_WEIGHTS = np.exp(-0.5 / (1.0 * 1.0) * _X ** 2)
GAUSS_WEIGHTS = (GAUSS_WEIGHTS / GAUSS_WEIGHTS.sum())[::-1].copy()
GAUSS_WEIGHTS.flags.writeable = False


class LineSpots(NamedTuple):
    """:func:`line_spots`' result: the columns of ``detect_line`` the rod matching reads."""

    u_px: np.ndarray        # (n,) centre, px of the line's own index
    ambiguous: np.ndarray   # (n,) bool: edge, close, merged or wide
    window_lo: np.ndarray   # (n,) int: the estimation window, inclusive
    window_hi: np.ndarray


@numba.njit(cache=True)
def background(p, half):
    """:func:`calib.detect.subtract_background` of ``p`` (n,), DN, with its default mask
    and ``window_px // 2 = half`` (px): the residual (n,), DN, and the noise sigma, DN.
    A pass whose mask repeats the previous one's is its background again: it stops."""
    n = p.size
    sigma = 0.0
    if n - 1 >= 2:
        d = np.empty(n - 1)
        for i in range(n - 1):
            d[i] = p[i + 1] - p[i]
        md = median(d)
        for i in range(n - 1):
            d[i] = abs(d[i] - md)
        sigma = 1.4826 * median(d) / np.sqrt(2.0)
    bg = median_filter(p, 2 * half + 1)
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(p[i] - bg[i]))
    sigma = max(sigma, 1e-12 * max(scale, 1.0))
    dd = np.arange(-half, half + 1).astype(np.float64)
    one = np.ones_like(dd)
    r, w, wp = np.empty(n), np.full(n, -1.0), np.empty(n)
    for _ in range(N_ITER):
        top = 0.0
        for i in range(n):
            r[i] = p[i] - bg[i]
            top = max(top, r[i])
        thresh = max(MASK_SNR * sigma, 1e-2 * top)
        same = True
        for i in range(n):
            hit = False
            for k in range(max(i - MASK_MARGIN_PX, 0), min(i + MASK_MARGIN_PX, n - 1) + 1):
                if r[k] > thresh:
                    hit = True
                    break
            wi = 0.0 if hit else 1.0
            same = same and w[i] == wi
            w[i] = wi
            wp[i] = w[i] * p[i]
        if same:              # the previous pass's mask: its background again, bit for bit
            break
        S0, S1, S2 = mask_moments(w, half)
        T0, T1 = correlate(wp, one, False), correlate(wp, dd, False)
        xs, ys = np.empty(n), np.empty(n)
        m = 0
        for i in range(n):
            det = S0[i] * S2[i] - S1[i] * S1[i]
            if S0[i] >= 3 and det > 1e-9 * max(S0[i] * S2[i], 1.0):
                xs[m], ys[m] = float(i), (S2[i] * T0[i] - S1[i] * T1[i]) / det
                m += 1
        if m == 0:
            break
        bg = interp_int(n, xs[:m], ys[:m])
    for i in range(n):
        r[i] = p[i] - bg[i]
    return r, sigma


@numba.njit(cache=True)
def _maxima(r, sigma, gw, min_snr, min_rel):
    # calib.detect._find_maxima(r, sigma, None, params): pixel indices and prominences
    n = r.size
    smooth = correlate(r, gw, True)
    top, low = 0.0, smooth[0]
    for i in range(n):
        top = max(top, smooth[i])
        low = min(low, smooth[i])
    floor = max(min_snr * sigma, min_rel * top)
    x = np.empty(n + 2)
    x[0], x[n + 1] = low, low
    for i in range(n):              # (not a slice assignment: +2 s of compile, its
        x[i + 1] = smooth[i]        # shape-mismatch message's string code)
    idx = np.empty(n, np.int64)
    prom = np.empty(n)
    m = 0
    i, i_max = 1, x.size - 1
    while i < i_max:                                 # find_peaks' local maxima
        if x[i - 1] < x[i]:
            ahead = i + 1
            while ahead < i_max and x[ahead] == x[i]:
                ahead += 1
            if x[ahead] < x[i]:
                pk = (i + ahead - 1) // 2
                if x[pk] >= floor:                   # height, then prominence
                    k, left_min = pk, x[pk]
                    while 0 <= k and x[k] <= x[pk]:
                        left_min = min(left_min, x[k])
                        k -= 1
                    k, right_min = pk, x[pk]
                    while k <= x.size - 1 and x[k] <= x[pk]:
                        right_min = min(right_min, x[k])
                        k += 1
                    pr = x[pk] - max(left_min, right_min)
                    if pr >= floor:
                        idx[m], prom[m] = pk - 1, pr
                        m += 1
                i = ahead
        i += 1
    for k in range(m):                               # snapped to the raw maximum
        a = max(0, idx[k] - 1)
        best = a
        for q in range(a, min(idx[k] + 2, n)):
            if r[q] > r[best]:
                best = q
        idx[k] = best
    return idx[:m], prom[:m]


@numba.njit(cache=True)
def _spots(line, gu, gv, gw, half, min_snr, min_rel, w_snr, w_rel, margin, min_sep,
           merge_valley, max_ratio):
    # detect_line(line, None, "centroid", group_px=(gu, gv), params=...): ok, u (px of the
    # line), ambiguous, window_lo, window_hi per spot
    r, sigma = background(line, half)
    idx, prom = _maxima(r, sigma, gw, min_snr, min_rel)
    W, m = r.size, idx.size
    mid = np.empty(max(m - 1, 0))
    for k in range(m - 1):
        mid[k] = 0.5 * (idx[k + 1] + idx[k])
    thr = interp(mid, gu, gv) if gu.size else np.zeros(max(m - 1, 0))
    first, last, top = np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64)
    multi = np.zeros(m, np.bool_)
    n = 0
    for j in range(m):                               # _group_maxima
        if n > 0 and idx[j] - last[n - 1] < thr[j - 1]:
            last[n - 1] = idx[j]
            multi[n - 1] = True
            if r[idx[j]] > r[top[n - 1]]:
                top[n - 1] = idx[j]
        else:
            first[n], last[n], top[n] = idx[j], idx[j], idx[j]
            n += 1
    u, amb = np.empty(n), np.zeros(n, np.bool_)
    lo_w, hi_w = np.empty(n, np.int64), np.empty(n, np.int64)
    fw = np.empty(n)
    for j in range(n):                               # _spot_row
        i = top[j]
        h = r[i]
        lim_lo = 0
        if j > 0:
            lim_lo = last[j - 1]
            for q in range(last[j - 1], first[j] + 1):
                if r[q] < r[lim_lo]:
                    lim_lo = q
        lim_hi = W - 1
        if j < n - 1:
            lim_hi = last[j]
            for q in range(last[j], first[j + 1] + 1):
                if r[q] < r[lim_hi]:
                    lim_hi = q
        t = max(w_snr * sigma, w_rel * h)
        a = first[j]
        while a > lim_lo and r[a - 1] > t:
            a -= 1
        b = last[j]
        while b < lim_hi and r[b + 1] > t:
            b += 1
        a, b = max(lim_lo, a - margin), min(lim_hi, b + margin)
        if b - a + 1 > PAIRWISE_BLOCK or b < a:
            return False, u, amb, lo_w, hi_w
        s = pairwise_sum(r, a, b - a + 1)
        if s > 0:
            xy = np.empty(b - a + 1)
            for q in range(a, b + 1):
                xy[q - a] = float(q) * r[q]
            u[j] = pairwise_sum(xy, 0, b - a + 1) / s
        else:
            u[j] = float(i)
        lo_w[j], hi_w[j] = a, b
        amb[j] = a == 0 or b == W - 1
        for k in (j - 1, j + 1):                     # neighbour_flag
            if 0 <= k < n:
                q = top[k]
                if abs(q - i) < min_sep:
                    amb[j] = True
                else:
                    low = r[min(i, q)]
                    for p in range(min(i, q), max(i, q) + 1):
                        low = min(low, r[p])
                    if low > merge_valley * min(r[i], r[q]):
                        amb[j] = True
        fw[j] = peak_fwhm(r, i)
    if n >= 3:                                       # wide_spots
        limit = max_ratio * median_small(fw)
        for j in range(n):
            if fw[j] > limit:
                amb[j] = True
    for j in range(n - 1):
        if not u[j + 1] > u[j]:
            return False, u, amb, lo_w, hi_w     # detect_line would sort them
    return True, u, amb, lo_w, hi_w


def line_spots(line, group_u_px, group_px, params: DetectorParams) -> LineSpots | None:
    """:func:`calib.detect.detect_line` (centroid) on a noise-free line, compiled.

    Parameters
    ----------
    line : ndarray, shape (W,)
        The predicted line (radiance per pixel; W >= 3, finite).
    group_u_px, group_px : ndarray, shape (k,) each
        ``group_px`` of ``detect_line`` as a pair along the line (the line's own pixel
        index; :func:`calib.rod_matching.group_px_for`); a constant ``g`` is
        ``([0.0], [g])``.
    params : DetectorParams

    Returns
    -------
    LineSpots, or None where the kernel declines (module docstring).
    """
    ok, u, amb, lo, hi = _spots(
        readonly(np.ascontiguousarray(line, dtype=float)),
        readonly(np.ascontiguousarray(group_u_px, dtype=float)),
        readonly(np.ascontiguousarray(group_px, dtype=float)), readonly(GAUSS_WEIGHTS),
        max(int(params.background_window_px) // 2, 2), float(params.min_snr),
        float(params.min_rel_prominence), float(params.window_snr), float(params.window_rel),
        int(params.window_margin_px), float(params.min_separation_px),
        float(params.merge_valley), float(params.max_width_ratio))
    return LineSpots(u, amb, lo, hi) if ok else None
