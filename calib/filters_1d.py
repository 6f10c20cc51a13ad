"""scipy.ndimage's 1-D filters and ``np.interp`` as numba kernels, bit for bit.

SYNOPSIS::

    from calib.filters_1d import correlate, median_filter, interp
    y = correlate(x, weights, nearest=False)   # scipy.ndimage.correlate1d(x, w, mode=...)

The compiled detector of :mod:`calib.line_kernel` runs ``detect_line``'s filters in one
kernel; these are those filters, each with the operations of the library's own code in
its order (``scipy/ndimage/src/ni_filters.c``, ``numpy/_core/src/multiarray/
compiled_base.c``), so that they give the same bits (``tests/test_line_kernel.py``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["correlate", "interp", "interp_int", "mask_moments", "median", "median_filter"]

_DBL_EPSILON = float(np.finfo(float).eps)


@numba.njit(cache=True)
def correlate(x, fw, nearest):
    """``scipy.ndimage.correlate1d(x, fw, mode="nearest" if nearest else "constant")``
    (cval 0, origin 0), bit for bit: ``x`` (n,) and finite weights ``fw`` (L,), any unit;
    returns (n,)."""
    n, L = x.size, fw.size
    s1 = L // 2
    s2 = L - s1 - 1
    sym = 0
    if L % 2 == 1:
        sym = 1
        for ii in range(1, L // 2 + 1):
            if abs(fw[ii + s1] - fw[s1 - ii]) > _DBL_EPSILON:
                sym = 0
                break
        if sym == 0:
            sym = -1
            for ii in range(1, L // 2 + 1):
                if abs(fw[s1 + ii] + fw[s1 - ii]) > _DBL_EPSILON:
                    sym = 0
                    break
    buf = np.empty(n + s1 + s2)
    for k in range(n + s1 + s2):
        j = k - s1
        if 0 <= j < n:
            buf[k] = x[j]
        elif nearest:
            buf[k] = x[0] if j < 0 else x[n - 1]
        else:
            buf[k] = 0.0
    out = np.empty(n)
    if sym == 0:
        for m in range(n):
            c = m + s1
            acc = buf[c + s2] * fw[s1 + s2]
            for jj in range(-s1, s2):
                acc += buf[c + jj] * fw[s1 + jj]
            out[m] = acc
        return out
    # symmetric (sgn 1) or antisymmetric (-1): acc = x[c] w0, then for d = s1 ... 1 in that
    # order acc += (x[c - d] + sgn x[c + d]) w[-d]. A pair of zeros adds a zero, which leaves
    # acc as it is unless acc is -0.0: those pairs are skipped (finite weights), so each
    # output visits only the nonzero samples of its window (the mask's sums are sparse)
    nz = np.flatnonzero(buf != 0.0)
    sgn = 1.0 if sym > 0 else -1.0
    for m in range(n):
        c = m + s1
        acc = buf[c] * fw[s1]
        li = np.searchsorted(nz, c - s1)               # nonzeros left of c, ascending
        ri = np.searchsorted(nz, c + s1, side="right") - 1   # right of c, descending
        last = s1 + 1
        while True:
            dl = c - nz[li] if li < nz.size and nz[li] < c else 0
            dr = nz[ri] - c if ri >= 0 and nz[ri] > c else 0
            d = max(dl, dr)
            if acc == 0.0 and math.copysign(1.0, acc) < 0.0:    # -0.0: the zeros count
                for z in range(last - 1, d, -1):
                    acc += (buf[c - z] + sgn * buf[c + z]) * fw[s1 - z]
            if d == 0:
                break
            acc += (buf[c - d] + sgn * buf[c + d]) * fw[s1 - d]
            li += dl == d
            ri -= dr == d
            last = d
        out[m] = acc
    return out


@numba.njit(cache=True)
def mask_moments(w, half):
    """``correlate1d(w, k, mode="constant")`` for ``k`` = ones, ``d`` and ``d * d``
    (``d = -half ... half``, px) of a 0/1 mask ``w`` (n,): sums of integers below 2**53,
    exact in any order, so taken from running sums. Returns three (n,) arrays."""
    n = w.size
    c0, c1, c2 = np.zeros(n + 1, np.int64), np.zeros(n + 1, np.int64), np.zeros(n + 1, np.int64)
    for k in range(n):
        v = np.int64(w[k])
        c0[k + 1], c1[k + 1], c2[k + 1] = c0[k] + v, c1[k] + v * k, c2[k] + v * k * k
    S0, S1, S2 = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        a, b = max(i - half, 0), min(i + half, n - 1) + 1
        s0, s1, s2 = c0[b] - c0[a], c1[b] - c1[a], c2[b] - c2[a]
        S0[i] = float(s0)
        S1[i] = float(s1 - i * s0)
        S2[i] = float(s2 - 2 * i * s1 + i * i * s0)
    return S0, S1, S2


@numba.njit(cache=True)
def median(a):
    """``np.median`` of a 1-D float array ``a`` (n,) without NaN (any unit)."""
    s = np.sort(a)
    m = s.size
    if m % 2 == 1:
        return s[m // 2]
    return (s[m // 2 - 1] + s[m // 2]) / 2.0


@numba.njit(cache=True)
def median_filter(p, size):
    """``scipy.ndimage.median_filter(p, size, mode="nearest")`` of ``p`` (n,) for an odd
    ``size`` (px), from a sorted sliding window (a median is one of the samples: exact)."""
    n, h = p.size, size // 2
    win = np.empty(size)
    for k in range(size):
        win[k] = p[min(max(k - h, 0), n - 1)]
    win.sort()
    out = np.empty(n)
    for i in range(n):
        out[i] = win[h]
        if i + 1 == n:
            break
        old, new = p[min(max(i - h, 0), n - 1)], p[min(i + 1 + h, n - 1)]
        if old == new:                             # the same window
            continue
        k = np.searchsorted(win, old)              # one copy of old leaves a hole at k,
        while k < size - 1 and win[k + 1] < new:   # which moves up past the values
            win[k] = win[k + 1]                    # below new ...
            k += 1
        while k > 0 and win[k - 1] > new:          # ... or down past those above it
            win[k] = win[k - 1]
            k -= 1
        win[k] = new
    return out


@numba.njit(cache=True)
def _on_segment(v, j, xp, fp):
    # np.interp's value at v within [xp[0], xp[-1]], j the largest index with xp[j] <= v
    if j == xp.size - 1 or xp[j] == v:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (v - xp[j]) + fp[j]


@numba.njit(cache=True)
def interp_int(n, xp, fp):
    """``np.interp(np.arange(n), xp, fp)``, bit for bit, for ``xp`` (k,) increasing
    integers (as floats) in [0, n), px, and ``fp`` (k,) (any unit)."""
    out = np.empty(n)
    j = 0
    L = xp.size
    for i in range(n):
        x = float(i)
        while j + 1 < L and xp[j + 1] <= x:
            j += 1
        if x < xp[0]:
            out[i] = fp[0]
        elif x > xp[L - 1]:
            out[i] = fp[L - 1]
        else:
            out[i] = _on_segment(x, j, xp, fp)
    return out


@numba.njit(cache=True)
def interp(x, xp, fp):
    """``np.interp(x, xp, fp)``, bit for bit, for finite ``x`` (m,) and non-decreasing
    ``xp`` (k,) (the largest ``j`` with ``xp[j] <= x``), px; ``fp`` (k,) (any unit)."""
    L = xp.size
    out = np.empty(x.size)
    for i in range(x.size):
        v = x[i]
        if v < xp[0]:
            out[i] = fp[0]
            continue
        if v > xp[L - 1]:
            out[i] = fp[L - 1]
            continue
        lo, hi = 0, L
        while lo < hi:
            mid = lo + ((hi - lo) >> 1)
            if v >= xp[mid]:
                lo = mid + 1
            else:
                hi = mid
        out[i] = _on_segment(v, lo - 1, xp, fp)
    return out
