"""Sub-pixel centres of the bright spots in one line profile or image.

SYNOPSIS::

    from calib.detect import detect_line, estimate_centre, subtract_background
    peaks = detect_line(img, estimator="centroid")           # one row per peak (PEAK_COLUMNS)
    residual, background, sigma_dn = subtract_background(profile)

The algorithm, its parameters and its known biases are described in
``docs/detection.md``; the pixel convention in ``docs/conventions.md``. Detected
``u`` is the observed, distorted ``u'`` of Eq. 7–8.

Related modules: :mod:`calib.line_image` (reading files), :mod:`calib.rod_matching`
(peaks to rods, :func:`~calib.rod_matching.detect_image`), :mod:`calib.detect_dir`
(a directory of images, :func:`~calib.detect_dir.detect_directory`).
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy import ndimage, signal

from .centre_estimators import (  # noqa: F401  (estimate_centre: re-exported, the SYNOPSIS)
    ESTIMATORS,
    estimate_centre,
    estimate_centre_with_fallback,
)
from .defaults import DETECT_BACKGROUND_WINDOW_PX
from .detector_params import DEFAULT_DETECTOR, DetectorParams
from .errors import InputError
from .filters_1d import mask_moments
from .line_image import LineImage

PEAK_COLUMNS = ("u_px", "amplitude", "width_px", "prominence", "saturated", "ambiguous", "note",
                "window_lo", "window_hi")


# -- background and noise -----------------------------------------------------------------
def noise_sigma(profile) -> float:
    """Robust noise standard deviation of a profile, DN, from the MAD of first differences."""
    d = np.diff(np.asarray(profile, dtype=float))
    if d.size < 2:
        return 0.0
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def _local_linear(p, w, half):
    # weighted least-squares line in a sliding window of 2*half+1 px, evaluated at its centre
    d = np.arange(-half, half + 1, dtype=float)
    one = np.ones_like(d)
    kw = dict(mode="constant", cval=0.0)
    # the 0/1 mask's own moments are sums of integers: exact in any order, so from running
    # sums (scipy's correlate1d's bits, tests/test_line_kernel.py) while below 2**53. w is
    # a fresh float array, the type the compiled detector passes: one specialisation
    S0, S1, S2 = (mask_moments(w, half) if float(w.size) ** 3 < 2.0**52 else
                  (ndimage.correlate1d(w, k, **kw) for k in (one, d, d * d)))
    T0 = ndimage.correlate1d(w * p, one, **kw)
    T1 = ndimage.correlate1d(w * p, d, **kw)
    det = S0 * S2 - S1 * S1
    ok = (S0 >= 3) & (det > 1e-9 * np.maximum(S0 * S2, 1.0))
    bg = np.full_like(p, np.nan)
    bg[ok] = (S2[ok] * T0[ok] - S1[ok] * T1[ok]) / det[ok]
    return bg


def subtract_background(profile, window_px: int = DETECT_BACKGROUND_WINDOW_PX,
                        mask_snr: float = 3.0, mask_margin_px: int = 5, n_iter: int = 3):
    """Background-subtracted profile and the noise estimate.

    A running median gives a first background; pixels more than ``mask_snr`` noise
    sigmas above it (dilated by ``mask_margin_px``) are masked, and the background is
    refitted as a sliding local straight line through the unmasked pixels (exact for a
    linear background, unbiased for zero-mean noise).

    Returns
    -------
    residual : ndarray, shape (W,)
        Profile minus background, DN.
    background : ndarray, shape (W,)
    sigma : float
        Noise standard deviation of the profile, DN (never below a tiny floor).
    """
    p = np.asarray(profile, dtype=float)
    half = max(int(window_px) // 2, 2)
    sigma = noise_sigma(p)
    bg = ndimage.median_filter(p, size=2 * half + 1, mode="nearest")
    scale = float(np.max(np.abs(p - bg))) if p.size else 0.0
    sigma = max(sigma, 1e-12 * max(scale, 1.0))
    last = None
    for _ in range(n_iter):
        r = p - bg
        thresh = max(mask_snr * sigma, 1e-2 * float(r.max(initial=0.0)))
        mask = ndimage.maximum_filter1d((r > thresh).astype(np.uint8), 2 * mask_margin_px + 1)
        if last is not None and np.array_equal(mask, last):
            break                     # the last pass's mask: its background again, bit for bit
        last = mask
        new = _local_linear(p, (mask == 0).astype(float), half)
        good = np.isfinite(new)
        if not good.any():
            break
        idx = np.arange(p.size)
        bg = np.interp(idx, idx[good], new[good])
    return p - bg, bg, sigma


# -- the rules of one spot (shared with the bias model, calib.rod_bias) -----------------------
def valley_index(r, i: int, k: int) -> int:
    """Index of the lowest sample of ``r`` between maxima at ``i <= k`` (inclusive): the
    limit that a spot's window never passes towards a neighbour."""
    return i + int(np.argmin(r[i:k + 1]))


def window_threshold(sigma_dn: float, height_dn: float,
                     params: DetectorParams = DEFAULT_DETECTOR) -> float:
    """Level the residual must exceed to extend a spot's window: ``window_snr`` noise
    sigmas and ``window_rel`` times the spot's height (DN; ``sigma_dn = 0``: noise-free)."""
    return max(params.window_snr * sigma_dn, params.window_rel * height_dn)


def spot_window(r, start_lo: int, start_hi: int, limit_lo: int, limit_hi: int,
                threshold_dn: float, margin_px: int) -> tuple[int, int]:
    """Estimation window of one spot, inclusive pixel indices ``(a, b)`` into ``r``.

    From ``start_lo`` down and ``start_hi`` up while ``r`` (DN, background-subtracted)
    exceeds ``threshold_dn`` (:func:`window_threshold`), plus ``margin_px`` each side,
    never past ``limit_lo`` / ``limit_hi`` (:func:`valley_index` towards each neighbour).
    """
    a = start_lo
    while a > limit_lo and r[a - 1] > threshold_dn:
        a -= 1
    b = start_hi
    while b < limit_hi and r[b + 1] > threshold_dn:
        b += 1
    return max(limit_lo, a - margin_px), min(limit_hi, b + margin_px)


def neighbour_flag(r, i: int, m: int, params: DetectorParams = DEFAULT_DETECTOR) -> str:
    """Why the spot whose maximum is at ``i`` is ambiguous because of its neighbour at
    ``m``: "close" (nearer than ``min_separation_px``), "merged" (the valley between them
    stays above ``merge_valley`` times the lower maximum of ``r``) or "" (neither)."""
    if abs(m - i) < params.min_separation_px:
        return "close"
    if r[min(i, m):max(i, m) + 1].min() > params.merge_valley * min(r[i], r[m]):
        return "merged"
    return ""


def wide_spots(fwhm_px, params: DetectorParams = DEFAULT_DETECTOR) -> np.ndarray:
    """Spots wider than ``max_width_ratio`` times the median FWHM (px, shape (n,)): two
    spots merged into one maximum; judged only with three spots or more, shape (n,) bool."""
    w = np.asarray(fwhm_px, dtype=float)
    if w.size < 3:
        return np.zeros(w.size, bool)
    return w > params.max_width_ratio * float(np.median(w))


# -- one line -----------------------------------------------------------------------------
def detect_line(profile_or_image, n_expected: int | None = None, estimator: str = "centroid",
                *, saturation_level: float | None = None, group_px=0.0,
                params: DetectorParams = DEFAULT_DETECTOR) -> pd.DataFrame:
    """Find the bright spots of one line and their sub-pixel centres.

    Parameters
    ----------
    profile_or_image : ndarray, shape (W,) or (rows, W), or LineImage
        Rows are averaged first. DN.
    n_expected : int, optional
        Keep at most this many peaks, the most prominent ones.
    estimator : {"centroid", "gaussian", "parabola"}
        See :func:`estimate_centre`.
    saturation_level : float, optional
        Clipping level, DN (a LineImage brings its own). Without it nothing is flagged.
    group_px : float or (ndarray (k,), ndarray (k,))
        Maxima closer than this are taken as one spot (window over all of them, note
        "multi"), e.g. the two humps of a rod lit by two lasers; 0 (default) groups none.
        A pair ``(u_px, px)`` gives it along the line, interpolated at the midpoint of
        the two maxima (constant beyond the ends): what
        :func:`calib.rod_matching.group_px_for` predicts (each rod's apparent diameter).
    params : DetectorParams
        Thresholds of peaks, windows and flags (:mod:`calib.detector_params`).

    Returns
    -------
    DataFrame
        Columns ``u_px, amplitude`` (height above background, DN), ``width_px`` (FWHM),
        ``prominence, saturated, ambiguous, note`` (why: edge, close, merged, wide,
        saturated; "multi" and "centroid_fallback", a Gaussian fit that failed, are
        informative only) and ``window_lo, window_hi`` (the estimation window, inclusive
        pixel indices), sorted by ``u_px``; ``attrs["noise_sigma"]`` is the noise of the
        averaged profile, DN.
    """
    if estimator not in ESTIMATORS:
        raise InputError(f"unknown estimator {estimator!r}; choose one of {', '.join(ESTIMATORS)}")
    prof, clipped = _line_profile(profile_or_image, saturation_level)
    r, _, sigma = subtract_background(prof, params.background_window_px)
    idx, prom = _find_maxima(r, sigma, n_expected, params)
    spots = _group_maxima(r, idx, group_px)
    rows = [_spot_row(r, sigma, spots, j, prom, clipped, estimator, params)
            for j in range(len(spots.members))]
    return _peak_table(rows, sigma, params)


def _line_profile(profile_or_image, saturation_level):
    # the row-averaged profile (W,) and the clipped columns (W,) bool, or None
    clipped = None
    if isinstance(profile_or_image, LineImage):
        clipped = profile_or_image.saturated.any(axis=0)
        data = profile_or_image.pixels
    else:
        data = np.asarray(profile_or_image)
        if not (data.dtype.kind in "ui" and data.ndim == 2):   # else summed exactly as ints
            data = np.asarray(data, dtype=float)
    if data.ndim == 2:
        if clipped is None and saturation_level is not None:
            clipped = data.max(axis=0) >= saturation_level
        prof = _row_mean(data)
    elif data.ndim == 1:
        prof = data
        if saturation_level is not None:
            clipped = data >= saturation_level
    else:
        raise InputError(f"a line must be 1-D or 2-D (rows, width), got shape {data.shape}")
    if prof.size < 3 or not np.all(np.isfinite(prof)):
        raise InputError("a line needs at least 3 finite pixel values")
    return prof, clipped


def _find_maxima(r, sigma, n_expected, params):
    # maxima of the residual r that pass the height and prominence floors: pixel indices
    # (snapped to the raw maximum near the smoothed one) and their prominences
    smooth = ndimage.gaussian_filter1d(r, 1.0, mode="nearest")   # steadier peak positions
    top = float(smooth.max(initial=0.0))
    floor = max(params.min_snr * sigma, params.min_rel_prominence * top)
    # padded so that a spot at the very first or last pixel is still a local maximum
    low = float(smooth.min())
    idx, props = signal.find_peaks(np.pad(smooth, 1, constant_values=low), height=floor,
                                   prominence=floor)
    idx = idx - 1
    prom = props["prominences"]
    if n_expected is not None and idx.size > n_expected:
        keep = np.sort(np.argsort(prom)[::-1][:n_expected])
        idx, prom = idx[keep], prom[keep]
    idx = np.array([max(0, i - 1) + int(np.argmax(r[max(0, i - 1):i + 2])) for i in idx], int)
    return idx, np.asarray(prom, float)


class _Spots(NamedTuple):     # per spot: indices into idx of its maxima; pixel of its
    members: list            # first, last and highest maximum
    first: list
    last: list
    top: list


def _group_maxima(r, idx, group_px) -> _Spots:
    # maxima closer than group_px are one spot (a rod lit by two lasers has two humps)
    if np.ndim(group_px) == 0:
        thr = np.full(max(idx.size - 1, 0), float(group_px))
    else:
        gu, gv = (np.asarray(v, dtype=float) for v in group_px)
        thr = np.interp(0.5 * (idx[1:] + idx[:-1]), gu, gv) if gu.size else \
            np.zeros(max(idx.size - 1, 0))
    groups = []
    for j in range(idx.size):
        if groups and idx[j] - idx[groups[-1][-1]] < thr[j - 1]:
            groups[-1].append(j)
        else:
            groups.append([j])
    return _Spots(groups, [idx[g[0]] for g in groups], [idx[g[-1]] for g in groups],
                  [idx[g[int(np.argmax(r[idx[g]]))]] for g in groups])


def _spot_row(r, sigma, spots: _Spots, j, prom, clipped, estimator, params) -> list:
    # one row of PEAK_COLUMNS for spot j (notes as a list; "wide" and ambiguous come later)
    n, W = len(spots.members), r.size
    i, h = spots.top[j], r[spots.top[j]]
    lo_lim = 0 if j == 0 else valley_index(r, spots.last[j - 1], spots.first[j])
    hi_lim = W - 1 if j == n - 1 else valley_index(r, spots.last[j], spots.first[j + 1])
    a, b = spot_window(r, spots.first[j], spots.last[j], lo_lim, hi_lim,
                       window_threshold(sigma, h, params), params.window_margin_px)
    u, fell_back = estimate_centre_with_fallback(r[a:b + 1], np.arange(a, b + 1), estimator,
                                                 i - a)
    notes = ["multi"] if len(spots.members[j]) > 1 else []
    if a == 0 or b == W - 1:
        notes.append("edge")
    for k in (j - 1, j + 1):
        if 0 <= k < n and (flag := neighbour_flag(r, i, spots.top[k], params)):
            notes.append(flag)
    sat = bool(clipped is not None and clipped[a:b + 1].any())
    if sat:
        notes.append("saturated")
    if fell_back:
        notes.append("centroid_fallback")
    return [u, float(h), _fwhm(r, i), float(prom[spots.members[j]].max()), sat, False, notes,
            int(a), int(b)]


def _fwhm(r, i) -> float:
    with warnings.catch_warnings():     # a plateau-topped spot has "prominence 0" here
        warnings.filterwarnings("ignore", "some peaks have", RuntimeWarning)
        return float(signal.peak_widths(r, [i], rel_height=0.5)[0][0])


def _peak_table(rows, sigma, params) -> pd.DataFrame:
    for row, wide in zip(rows, wide_spots([row[2] for row in rows], params)):
        if wide:
            row[6].append("wide")
    for row in rows:
        row[5] = any(s in row[6] for s in ("edge", "close", "merged", "wide"))
        row[6] = ";".join(dict.fromkeys(row[6]))
    df = _typed_peaks(rows)
    df.attrs["noise_sigma"] = sigma
    u = df["u_px"].to_numpy()
    return df if np.all(u[1:] > u[:-1]) else df.sort_values("u_px", ignore_index=True)


def _typed_peaks(rows: list) -> pd.DataFrame:
    # typed columns straight from the rows (a per-column astype of a row-built frame cost
    # more than the detection itself); the same frame, dtypes included
    if not rows:
        return pd.DataFrame(rows, columns=list(PEAK_COLUMNS)).astype(
            {"u_px": float, "amplitude": float, "width_px": float, "prominence": float,
             "saturated": bool, "ambiguous": bool, "note": str})
    cols = list(zip(*rows))
    types = (float, float, float, float, bool, bool, None, np.int64, np.int64)
    return pd.DataFrame({c: pd.array(v, dtype=str) if t is None else np.array(v, dtype=t)
                         for c, v, t in zip(PEAK_COLUMNS, cols, types)})


def _row_mean(data: np.ndarray) -> np.ndarray:
    """Mean over rows (axis 0), float64: integer pixels are summed as int64, which is the
    float64 sum exactly (every partial sum is an integer below 2**53), then divided as
    ``ndarray.mean`` divides."""
    info = np.iinfo(data.dtype) if data.dtype.kind in "ui" else None
    if info is not None and data.shape[0] * max(float(info.max), -float(info.min)) < 2**53:
        return np.true_divide(data.sum(axis=0, dtype=np.int64).astype(float), data.shape[0])
    return np.asarray(data, dtype=float).mean(axis=0)
