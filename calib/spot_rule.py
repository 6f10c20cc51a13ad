"""The bias model's noise-free spot rule, compiled: every image of one camera in one call.

SYNOPSIS::

    from calib.spot_rule import spot_rule_images
    res = spot_rule_images(start, idx, vals, rod, bounds, width_px, params)
    res.status          # (n_images,): OK, EMPTY (no light) or DECLINED (the detector's call)
    res.u_px, res.has, res.ambiguous     # (N,) per rod, in the rods' order

:mod:`calib.rod_bias` predicts the line a camera records off the rods as pixel taps
(:func:`calib.pixel_response.pixel_taps`) and, on the fast path, finds each rod's spot by
``detect_line``'s own window and flag rules on the noise-free line, with the centroid
(:func:`calib.detect.valley_index`, :func:`~calib.detect.window_threshold`,
:func:`~calib.detect.spot_window`, :func:`~calib.detect.neighbour_flag`,
:func:`~calib.detect.wide_spots`, :func:`calib.centre_estimators.estimate_centre`; the rule
is ``calib.rod_bias``'s ``_spot_centres``). This module is that rule as one numba kernel
over all the images of a camera, operation for operation, so that it gives the same bits:

* each image's per-rod profile is summed from the taps in their order (as ``np.bincount``)
  and over the rods in their order (as ``ndarray.sum(axis=0)``);
* the centroid's two sums are numpy's pairwise summation (``numpy/_core/src/umath/
  loops_utils.h.src``: eight accumulators up to 128 values; a wider window is declined);
* the FWHM of ``scipy.signal.peak_widths`` (its prominences and interpolated crossings,
  ``scipy/signal/_peak_finding_utils.pyx``) and the median of ``np.median``.

An image where two rods' maxima share a pixel (the order of a sort of ties), or where the
rule itself declines (a split or shifted support, an empty window), is left to the Python
rule and the detector (``DECLINED``). ``tests/test_bias_speed.py`` checks the kernel against
the Python rule on every image of the bias reference and on random placements.
Units: ``docs/conventions.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from .detector_params import DetectorParams

__all__ = ["DECLINED", "EMPTY", "OK", "PAIRWISE_BLOCK", "SpotRule", "median_small", "pairwise_sum",
           "peak_fwhm", "spot_rule_images"]

#: Status of an image: the rule found every lit rod's spot.
OK = 0
#: ... no rod is lit (no spot, nothing flagged).
EMPTY = 1
#: ... the rule declines: the Python rule and the detector decide.
DECLINED = 2
#: numpy's pairwise summation block (``PW_BLOCKSIZE``); a wider window is declined.
PAIRWISE_BLOCK = 128


class SpotRule(NamedTuple):
    """:func:`spot_rule_images`' result."""

    status: np.ndarray      # (n_images,) int: OK, EMPTY or DECLINED
    u_px: np.ndarray        # (N,) centroid of each rod's spot, px (NaN: no spot)
    has: np.ndarray         # (N,) bool: the rod lights some pixel
    ambiguous: np.ndarray   # (N,) bool: close, merged, wide, at the sensor's edge or crowded


@numba.njit(cache=True)
def pairwise_sum(a, lo, n):
    # numpy's pairwise summation of a[lo:lo + n] (contiguous float64), bit for bit, for
    # n <= PAIRWISE_BLOCK (numba's cache does not keep a recursive kernel)
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    if n <= PAIRWISE_BLOCK:
        r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
        r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
        i = 8
        while i < n - (n % 8):
            r0 += a[lo + i]
            r1 += a[lo + i + 1]
            r2 += a[lo + i + 2]
            r3 += a[lo + i + 3]
            r4 += a[lo + i + 4]
            r5 += a[lo + i + 5]
            r6 += a[lo + i + 6]
            r7 += a[lo + i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += a[lo + i]
            i += 1
        return res
    return np.nan                 # longer: halves (the caller declines such a window)


@numba.njit(cache=True)
def peak_fwhm(x, peak):
    # scipy.signal.peak_widths(x, [peak], rel_height=0.5)[0][0], with its prominence
    top = x[peak]
    i = peak
    left_min, left_base = top, peak
    while 0 <= i and x[i] <= top:
        if x[i] < left_min:
            left_min, left_base = x[i], i
        i -= 1
    i = peak
    right_min, right_base = top, peak
    while i <= x.size - 1 and x[i] <= top:
        if x[i] < right_min:
            right_min, right_base = x[i], i
        i += 1
    prominence = top - (left_min if left_min > right_min else right_min)
    height = top - prominence * 0.5
    i = peak
    while left_base < i and height < x[i]:
        i -= 1
    left_ip = float(i)
    if x[i] < height:
        left_ip += (height - x[i]) / (x[i + 1] - x[i])
    i = peak
    while i < right_base and height < x[i]:
        i += 1
    right_ip = float(i)
    if x[i] < height:
        right_ip -= (height - x[i]) / (x[i - 1] - x[i])
    return right_ip - left_ip


@numba.njit(cache=True)
def _insertion_order(key):
    # indices that sort key (n,) ascending (stable); n is a few rods: insertion sort
    # (np.argsort compiles for seconds)
    n = key.size
    order = np.arange(n)
    for i in range(1, n):
        j = i
        while j > 0 and key[order[j - 1]] > key[order[j]]:
            order[j - 1], order[j] = order[j], order[j - 1]
            j -= 1
    return order


@numba.njit(cache=True)
def median_small(w):
    s = w[_insertion_order(w)]
    m = s.size
    if m % 2 == 1:
        return s[m // 2]
    return (s[m // 2 - 1] + s[m // 2]) / 2.0


@numba.njit(cache=True)
def _one_image(own, lo, u_axis, width_px, snr, rel, margin, min_sep, merge_valley,
               max_ratio, u, has, amb):
    # _spot_centres of calib.rod_bias on one image's per-rod profile own (n, size) at
    # pixel lo; fills u, has, amb (n,) and returns OK, EMPTY or DECLINED
    n, W = own.shape
    top_all = 0.0
    for j in range(n):
        for p in range(W):
            if own[j, p] > top_all:
                top_all = own[j, p]
    if not top_all > 0.0:
        return EMPTY
    prof = own[0].copy()
    for j in range(1, n):
        for p in range(W):
            prof[p] += own[j, p]
    peak = np.full(n, -1, np.int64)
    for j in range(n):
        best = -1.0
        for p in range(W):
            if own[j, p] > 0.0:
                has[j] = True
                v = prof[p]
            else:
                v = 0.0
            if v > best:
                best, peak[j] = v, p
        if not has[j]:
            peak[j] = -1
    order = _insertion_order(peak)
    order = order[n - int(has.sum()):]          # the lit rods, by their maximum's pixel
    m = order.size
    for k in range(m - 1):
        if peak[order[k]] == peak[order[k + 1]]:
            return DECLINED                          # ties: the Python sort's order
    valley = np.empty(max(m - 1, 0), np.int64)
    flag = np.zeros(max(m - 1, 0), np.bool_)
    for k in range(m - 1):
        i, q = peak[order[k]], peak[order[k + 1]]
        best_v, vi = prof[i], i
        for p in range(i, q + 1):
            if prof[p] < best_v:
                best_v, vi = prof[p], p
        valley[k] = vi
        if abs(q - i) < min_sep:
            flag[k] = True
        elif best_v > merge_valley * min(prof[i], prof[q]):
            flag[k] = True
    for k in range(m):
        j = order[k]
        i = peak[j]
        h = prof[i]
        a0, b0 = snr * 0.0, rel * h
        t = b0 if b0 > a0 else a0
        first, last, count = -1, -1, 0
        for p in range(W):
            if own[j, p] >= t:
                if first < 0:
                    first = p
                last = p
                count += 1
        if count == 0 or last - first + 1 != count or not first <= i <= last:
            return DECLINED
        lim_lo = valley[k - 1] if k > 0 else 0
        lim_hi = valley[k] if k < m - 1 else W - 1
        a = max(first, lim_lo)
        while a > lim_lo and prof[a - 1] > t:
            a -= 1
        b = min(last, lim_hi)
        while b < lim_hi and prof[b + 1] > t:
            b += 1
        a, b = max(lim_lo, a - margin), min(lim_hi, b + margin)
        if a > b or b - a + 1 > PAIRWISE_BLOCK:
            return DECLINED
        s = pairwise_sum(prof, a, b - a + 1)
        if s > 0:
            xy = np.empty(b - a + 1)
            for p in range(a, b + 1):
                xy[p - a] = float(p) * prof[p]
            c = pairwise_sum(xy, 0, b - a + 1) / s
        else:
            c = float(i)
        u[j] = float(lo) + c
        amb[j] = (k > 0 and flag[k - 1]) or (k < m - 1 and flag[k])
        if lo + a <= 0 or lo + b >= width_px - 1:
            amb[j] = True
    if m >= 3:                                       # two spots merged into one ("wide")
        fw = np.empty(m)
        for k in range(m):
            fw[k] = peak_fwhm(prof, peak[order[k]])
        limit = max_ratio * median_small(fw)
        for k in range(m):
            if fw[k] > limit:
                amb[order[k]] = True
    for j in range(n):                               # predicted neighbour nearer than min_sep
        crowded, nan = False, np.isnan(u_axis[j])
        for q in range(n):
            if q != j:
                if np.isnan(u_axis[q]):
                    nan = True
                elif abs(u_axis[j] - u_axis[q]) < min_sep:
                    crowded = True
        if crowded and not nan:
            amb[j] = True
    return OK


@numba.njit(cache=True)
def _images(idx, vals, rod, bounds, s_bounds, u_axis, width_px, snr, rel, margin, min_sep,
            merge_valley, max_ratio):
    n_img = bounds.size - 1
    N = bounds[-1]
    status = np.empty(n_img, np.int64)
    u = np.full(N, np.nan)
    has = np.zeros(N, np.bool_)
    amb = np.zeros(N, np.bool_)
    T = idx.shape[1]
    for g in range(n_img):
        r0, r1, s0, s1 = bounds[g], bounds[g + 1], s_bounds[g], s_bounds[g + 1]
        if s0 == s1:
            status[g] = EMPTY
            continue
        lo, hi = idx[s0, 0], idx[s0, T - 1]
        for k in range(s0, s1):
            lo = min(lo, idx[k, 0])
            hi = max(hi, idx[k, T - 1])
        own = np.zeros((r1 - r0, hi - lo + 1))
        for k in range(s0, s1):                     # np.bincount's order
            for t in range(T):
                own[rod[k] - r0, idx[k, t] - lo] += vals[k, t]
        st = _one_image(own, lo, u_axis[r0:r1], width_px, snr, rel, margin, min_sep,
                        merge_valley, max_ratio, u[r0:r1], has[r0:r1], amb[r0:r1])
        status[g] = st
        if st != OK:
            u[r0:r1] = np.nan
            has[r0:r1] = False
            amb[r0:r1] = False
    return status, u, has, amb


def spot_rule_images(idx, vals, rod, bounds, u_axis_px, width_px: int,
                     params: DetectorParams) -> SpotRule:
    """The noise-free spot rule (module docstring) on every image of one camera.

    Parameters
    ----------
    idx : ndarray of int, shape (K, T)
        Each sample's pixels (:func:`calib.pixel_response.pixel_taps`), increasing along T.
    vals : ndarray, shape (K, T)
        Its share of them, radiance.
    rod : ndarray of int, shape (K,)
        The rod of each sample, non-decreasing (the rods of one image are consecutive).
    bounds : ndarray of int, shape (n_images + 1,)
        Image ``g`` holds rods ``bounds[g]`` to ``bounds[g + 1] - 1``.
    u_axis_px : ndarray, shape (N,)
        Projection of each rod's axis, px (NaN behind the camera).
    width_px : int
        Sensor width, px.
    params : DetectorParams
        The detector's thresholds (:mod:`calib.detector_params`).

    Returns
    -------
    SpotRule
        Per image its status; per rod (of OK images) the centre, whether it is lit and
        its flags except occlusion (the caller adds :func:`calib.rod_matching.
        occluded_rods`); NaN and False elsewhere.
    """
    bounds = np.ascontiguousarray(bounds, dtype=np.int64)
    rod = np.ascontiguousarray(rod, dtype=np.int64)
    s_bounds = np.searchsorted(rod, bounds).astype(np.int64)
    status, u, has, amb = _images(
        np.ascontiguousarray(idx, dtype=np.int64), np.ascontiguousarray(vals, dtype=float),
        rod, bounds, s_bounds, np.ascontiguousarray(u_axis_px, dtype=float), int(width_px),
        float(params.window_snr), float(params.window_rel), int(params.window_margin_px),
        float(params.min_separation_px), float(params.merge_valley),
        float(params.max_width_ratio))
    return SpotRule(status, u, has, amb)
