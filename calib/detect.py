"""Sub-pixel rod centres in line images, matched to the rods of the target.

SYNOPSIS::

    from calib.detect import read_line_image, detect_line, detect_image, detect_directory
    img = read_line_image("out/render/cam1_t00.png")        # (rows, width) float64
    peaks = detect_line(img, estimator="centroid")           # one row per peak
    rods = detect_image("out/render/cam1_t00.png", n_rods=8, predicted_u=u_pred_px)
    obs, report = detect_directory("out/render")             # observations for calibrate

The algorithm, its parameters and its known biases are described in
``docs/detection.md``; the pixel convention (centre of pixel ``i`` is ``u = i``)
in ``docs/conventions.md``. Detected ``u`` is the observed, distorted ``u'`` of
Eq. 7–8.
"""

from __future__ import annotations

import json
import math
import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy import ndimage, optimize, signal, special

from .errors import ImageError, InputError
from .model import CameraParams, camera_coords, project

ESTIMATORS = ("centroid", "gaussian", "parabola")
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_TIFF_MAGIC = (b"II*\x00", b"MM\x00*")
_BGR_TO_GRAY = np.array([0.114, 0.587, 0.299])       # ITU-R BT.601 luma, OpenCV's BGR order
PEAK_COLUMNS = ("u_px", "amplitude", "width_px", "prominence", "saturated", "ambiguous", "note",
                "window_lo", "window_hi")
ROD_COLUMNS = ("rod", "found", "u_px", "u_pred_px", "amplitude", "width_px", "saturated",
               "ambiguous", "reason")


# -- reading ------------------------------------------------------------------------------
@dataclass(frozen=True)
class LineImage:
    """A line image as read from disk.

    Attributes
    ----------
    pixels : ndarray, shape (rows, width), float64
        Grey values in DN (colour images converted with BT.601 luma weights).
    saturated : ndarray, shape (rows, width), bool
        Pixels at or above ``saturation_level`` (in any colour channel).
    bit_depth : int
        Bits per sample of the file, 8 or 16.
    saturation_level : float
        Value at which the sensor clips, DN.
    path : str
    """

    pixels: np.ndarray
    saturated: np.ndarray
    bit_depth: int
    saturation_level: float
    path: str = "<array>"


def _check_png_chunks(data: bytes, name: str) -> None:
    # walk the chunks first: a clear message, and libpng never prints its own to stderr
    pos = len(_PNG_MAGIC)
    while True:
        if pos + 12 > len(data):
            raise ImageError(f"{name}: truncated PNG (no IEND chunk)")
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        end = pos + 12 + length
        if end > len(data):
            raise ImageError(f"{name}: truncated PNG (chunk {kind!r} runs past the end)")
        (crc,) = struct.unpack(">I", data[end - 4:end])
        if zlib.crc32(data[pos + 4:end - 4]) != crc:
            raise ImageError(f"{name}: corrupt PNG (bad checksum in chunk {kind!r})")
        if kind == b"IEND":
            return
        pos = end


def load_line_image(path, saturation_level: float | None = None) -> LineImage:
    """Read an 8- or 16-bit grey or colour PNG or TIFF line image (one row or more).

    Parameters
    ----------
    path : str or Path
    saturation_level : float, optional
        Clipping level in DN. Default ``2**bit_depth - 1``; a 12-bit sensor stored in
        a 16-bit file needs 4095 here.

    Raises
    ------
    ImageError
        Missing, empty, non-image, corrupt or truncated file, or an unsupported sample type.
    """
    name = str(path)
    p = Path(path)
    if not p.is_file():
        raise ImageError(f"{name}: no such image file")
    data = p.read_bytes()
    if not data:
        raise ImageError(f"{name}: empty file")
    if data.startswith(_PNG_MAGIC):
        _check_png_chunks(data, name)
    elif data[:4] not in _TIFF_MAGIC:
        raise ImageError(f"{name}: not a PNG or TIFF file")
    level_before = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # our message suffices
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    finally:
        cv2.utils.logging.setLogLevel(level_before)
    if img is None or img.size == 0:
        raise ImageError(f"{name}: cannot decode the image (corrupt or truncated file?)")
    if img.dtype == np.uint8:
        bits = 8
    elif img.dtype == np.uint16:
        bits = 16
    else:
        raise ImageError(f"{name}: unsupported sample type {img.dtype}; need 8- or 16-bit")
    level = float(2**bits - 1) if saturation_level is None else float(saturation_level)
    if not (math.isfinite(level) and level > 0):
        raise ImageError(f"{name}: saturation level must be a positive number, got {level}")
    if img.ndim == 3:
        if img.shape[2] in (1, 2):                   # grey (+ alpha)
            clipped = img[:, :, 0] >= level
            img = img[:, :, 0].astype(np.float64)
        elif img.shape[2] in (3, 4):                 # BGR (+ alpha): luma; clipped: any channel
            clipped = (img[:, :, :3] >= level).any(axis=2)
            img = img[:, :, :3].astype(np.float64) @ _BGR_TO_GRAY
        else:
            raise ImageError(f"{name}: unsupported number of channels {img.shape[2]}")
    else:
        clipped = img >= level
        img = img.astype(np.float64)
    if img.shape[1] < 3:
        raise ImageError(f"{name}: image is {img.shape[1]} px wide; need at least 3")
    return LineImage(img, clipped, bits, level, name)


def read_line_image(path) -> np.ndarray:
    """Pixels of :func:`load_line_image`, shape (rows, width), float64, DN."""
    return load_line_image(path).pixels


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
    S0 = ndimage.correlate1d(w, one, **kw)
    S1 = ndimage.correlate1d(w, d, **kw)
    S2 = ndimage.correlate1d(w, d * d, **kw)
    T0 = ndimage.correlate1d(w * p, one, **kw)
    T1 = ndimage.correlate1d(w * p, d, **kw)
    det = S0 * S2 - S1 * S1
    ok = (S0 >= 3) & (det > 1e-9 * np.maximum(S0 * S2, 1.0))
    bg = np.full_like(p, np.nan)
    bg[ok] = (S2[ok] * T0[ok] - S1[ok] * T1[ok]) / det[ok]
    return bg


def subtract_background(profile, window_px: int = 101, mask_snr: float = 3.0,
                        mask_margin_px: int = 5, n_iter: int = 3):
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
    for _ in range(n_iter):
        r = p - bg
        thresh = max(mask_snr * sigma, 1e-2 * float(r.max(initial=0.0)))
        mask = ndimage.maximum_filter1d((r > thresh).astype(np.uint8), 2 * mask_margin_px + 1)
        new = _local_linear(p, (mask == 0).astype(float), half)
        good = np.isfinite(new)
        if not good.any():
            break
        idx = np.arange(p.size)
        bg = np.interp(idx, idx[good], new[good])
    return p - bg, bg, sigma


# -- centre estimators --------------------------------------------------------------------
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
        fit of a pixel-integrated Gaussian plus a constant (exact for such a spot).
        ``parabola``: 3-point Gaussian interpolation (parabola through log values; plain
        values if one is not positive) around the highest sample.
    i_peak : int, optional
        Index into ``y`` of the maximum (default: argmax).
    """
    y = np.asarray(y, dtype=float)
    x = np.asarray(x, dtype=float)
    k = int(np.argmax(y)) if i_peak is None else int(i_peak)
    if estimator == "centroid":
        s = y.sum()
        return float((x * y).sum() / s) if s > 0 else float(x[k])
    if estimator == "parabola":
        if k == 0 or k == y.size - 1:
            return float(x[k])
        a, b, c = y[k - 1], y[k], y[k + 1]
        if min(a, b, c) > 0:
            a, b, c = math.log(a), math.log(b), math.log(c)
        den = a - 2 * b + c
        return float(x[k] + (0.5 * (a - c) / den if den < 0 else 0.0))
    if estimator == "gaussian":
        c0 = estimate_centre(y, x, "centroid", k)
        w = np.clip(y, 0, None)
        s0 = math.sqrt(max((w * (x - c0) ** 2).sum() / max(w.sum(), 1e-300) - 1 / 12, 0.09))
        p0 = [max(y.sum(), 1e-300), c0, s0, 0.0]
        if y.size < 5:
            return c0
        try:
            res = optimize.least_squares(lambda q: _pixel_gauss(x, *q) - y, p0,
                                         jac=lambda q: _pixel_gauss_jac(x, *q), method="lm",
                                         xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=200)
        except (ValueError, np.linalg.LinAlgError):
            return c0
        c = float(res.x[1])
        return c if (res.success and x[0] <= c <= x[-1] and res.x[0] > 0) else c0
    raise InputError(f"unknown estimator {estimator!r}; choose one of {', '.join(ESTIMATORS)}")


# -- one line -----------------------------------------------------------------------------
def detect_line(profile_or_image, n_expected: int | None = None, estimator: str = "centroid",
                *, saturation_level: float | None = None, min_snr: float = 6.0,
                min_rel_prominence: float = 0.02, window_snr: float = 3.0,
                window_rel: float = 0.02, window_margin_px: int = 2,
                min_separation_px: float = 6.0, merge_valley: float = 0.5,
                max_width_ratio: float = 1.6, group_px: float = 0.0,
                background_window_px: int = 101) -> pd.DataFrame:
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
    min_snr, min_rel_prominence : float
        A peak needs a height above the background and a prominence of ``min_snr`` noise
        sigmas and of ``min_rel_prominence`` times the highest peak.
    window_snr, window_rel, window_margin_px :
        The estimation window runs while the residual exceeds ``window_snr`` sigmas and
        ``window_rel`` times the peak height, plus ``window_margin_px`` on each side,
        never past the valley towards a neighbouring peak.
    min_separation_px, merge_valley : float
        Peaks closer than ``min_separation_px``, or whose valley stays above
        ``merge_valley`` times the lower one, are flagged ambiguous.
    group_px : float
        Maxima closer than this are taken as one spot (window over all of them, note
        "multi"), e.g. the two humps of a rod lit by two lasers; 0 (default) groups none.
        :func:`detect_directory` sets it to the predicted apparent rod diameter.
    max_width_ratio : float
        With three peaks or more, a peak wider (FWHM) than this times the median width
        is flagged ambiguous: two spots merged into one maximum.

    Returns
    -------
    DataFrame
        Columns ``u_px, amplitude`` (height above background, DN), ``width_px`` (FWHM),
        ``prominence, saturated, ambiguous, note`` (why: edge, close, merged, wide,
        saturated; "multi" is informative only) and ``window_lo, window_hi`` (the
        estimation window, inclusive pixel indices), sorted by ``u_px``;
        ``attrs["noise_sigma"]`` is the noise of the averaged profile, DN.
    """
    if estimator not in ESTIMATORS:
        raise InputError(f"unknown estimator {estimator!r}; choose one of {', '.join(ESTIMATORS)}")
    clipped = None
    if isinstance(profile_or_image, LineImage):
        clipped = profile_or_image.saturated.any(axis=0)
        data = profile_or_image.pixels
    else:
        data = np.asarray(profile_or_image, dtype=float)
    if data.ndim == 2:
        if clipped is None and saturation_level is not None:
            clipped = (data >= saturation_level).any(axis=0)
        prof = data.mean(axis=0)
    elif data.ndim == 1:
        prof = data
        if saturation_level is not None:
            clipped = data >= saturation_level
    else:
        raise InputError(f"a line must be 1-D or 2-D (rows, width), got shape {data.shape}")
    if prof.size < 3 or not np.all(np.isfinite(prof)):
        raise InputError("a line needs at least 3 finite pixel values")
    r, _, sigma = subtract_background(prof, background_window_px)
    smooth = ndimage.gaussian_filter1d(r, 1.0, mode="nearest")   # steadier peak positions
    top = float(smooth.max(initial=0.0))
    floor = max(min_snr * sigma, min_rel_prominence * top)
    # padded so that a spot at the very first or last pixel is still a local maximum
    low = float(smooth.min())
    idx, props = signal.find_peaks(np.pad(smooth, 1, constant_values=low), height=floor,
                                   prominence=floor)
    idx = idx - 1
    if n_expected is not None and idx.size > n_expected:
        keep = np.sort(np.argsort(props["prominences"])[::-1][:n_expected])
        idx, props = idx[keep], {k: v[keep] for k, v in props.items()}
    # snap to the raw maximum near the smoothed one
    idx = np.array([max(0, i - 1) + int(np.argmax(r[max(0, i - 1):i + 2])) for i in idx], int)
    prom = np.asarray(props["prominences"], float)
    # maxima closer than group_px are one spot (a rod lit by two lasers has two humps)
    groups = []
    for j in range(idx.size):
        if groups and idx[j] - idx[groups[-1][-1]] < group_px:
            groups[-1].append(j)
        else:
            groups.append([j])
    rows = []
    n = len(groups)
    W = r.size
    first = [idx[g[0]] for g in groups]
    last = [idx[g[-1]] for g in groups]
    top_i = [idx[g[int(np.argmax(r[idx[g]]))]] for g in groups]
    for j, g in enumerate(groups):
        i = top_i[j]
        h = r[i]
        lo_lim = 0 if j == 0 else last[j - 1] + int(np.argmin(r[last[j - 1]:first[j] + 1]))
        hi_lim = W - 1 if j == n - 1 else last[j] + int(np.argmin(r[last[j]:first[j + 1] + 1]))
        t = max(window_snr * sigma, window_rel * h)
        a = first[j]
        while a > lo_lim and r[a - 1] > t:
            a -= 1
        b = last[j]
        while b < hi_lim and r[b + 1] > t:
            b += 1
        a, b = max(lo_lim, a - window_margin_px), min(hi_lim, b + window_margin_px)
        x = np.arange(a, b + 1)
        u = estimate_centre(r[a:b + 1], x, estimator, i - a)
        notes = ["multi"] if len(g) > 1 else []
        if a == 0 or b == W - 1:
            notes.append("edge")
        for k in (j - 1, j + 1):
            if 0 <= k < n:
                v = r[min(i, top_i[k]):max(i, top_i[k]) + 1].min()
                if abs(top_i[k] - i) < min_separation_px:
                    notes.append("close")
                elif v > merge_valley * min(h, r[top_i[k]]):
                    notes.append("merged")
        sat = bool(clipped is not None and clipped[a:b + 1].any())
        if sat:
            notes.append("saturated")
        width = float(signal.peak_widths(r, [i], rel_height=0.5)[0][0])
        rows.append([u, float(h), width, float(prom[g].max()), sat, False, notes,
                     int(a), int(b)])
    if len(rows) >= 3:
        med = float(np.median([row[2] for row in rows]))
        for row in rows:
            if row[2] > max_width_ratio * med:
                row[6].append("wide")
    for row in rows:
        row[5] = any(s in row[6] for s in ("edge", "close", "merged", "wide"))
        row[6] = ";".join(dict.fromkeys(row[6]))
    df = pd.DataFrame(rows, columns=list(PEAK_COLUMNS))
    df = df.astype({"u_px": float, "amplitude": float, "width_px": float, "prominence": float,
                    "saturated": bool, "ambiguous": bool, "note": str})
    df.attrs["noise_sigma"] = sigma
    return df.sort_values("u_px", ignore_index=True)


# -- matching -----------------------------------------------------------------------------
def _align(pu, qu, gate, shift):
    # order-preserving alignment of sorted peaks pu (m) to sorted predictions qu (n):
    # match cost (p - q - shift)^2 within the gate, skipping either side costs gate^2
    m, n = pu.size, qu.size
    skip = gate * gate
    D = np.zeros((m + 1, n + 1))
    D[:, 0] = np.arange(m + 1) * skip
    D[0, :] = np.arange(n + 1) * skip
    for i in range(1, m + 1):
        for j in range(1, n + 1):
            d = pu[i - 1] - qu[j - 1] - shift
            best = min(D[i - 1, j], D[i, j - 1]) + skip
            D[i, j] = min(best, D[i - 1, j - 1] + d * d) if abs(d) <= gate else best
    pairs, i, j = [], m, n
    while i > 0 and j > 0:
        d = pu[i - 1] - qu[j - 1] - shift
        if abs(d) <= gate and math.isclose(D[i, j], D[i - 1, j - 1] + d * d, abs_tol=1e-9):
            pairs.append((i - 1, j - 1))
            i, j = i - 1, j - 1
        elif math.isclose(D[i, j], D[i - 1, j] + skip, abs_tol=1e-9):
            i -= 1
        else:
            j -= 1
    return pairs[::-1]


def match_rods(peaks: pd.DataFrame, n_rods: int, predicted_u=None, orientation: int = +1, *,
               width_px: int | None = None, occluded=None, max_offset_px: float | None = None,
               min_separation_px: float = 6.0) -> pd.DataFrame:
    """Assign detected peaks to rods by their order along the line.

    Parameters
    ----------
    peaks : DataFrame
        Output of :func:`detect_line`.
    n_rods : int
        Rods on the target, indexed 0 … n_rods−1.
    predicted_u : array-like, shape (n_rods,), optional
        Predicted ``u`` of each rod from a nominal model, px (NaN: behind the camera).
        They set the orientation and say which rods are missing when fewer peaks than
        rods are found (order-preserving alignment with gaps, refined for a common shift).
    orientation : {+1, -1}
        Without predictions: +1 puts rod 0 at the smallest ``u``, −1 at the largest.
    width_px : int, optional
        Sensor width; predictions outside ``[-0.5, width_px - 0.5]`` are "outside_field".
    occluded : array-like of bool, shape (n_rods,), optional
        Rods whose silhouette another, nearer rod overlaps (from the nominal geometry):
        missing ones get the reason "occluded", found ones are flagged ambiguous.
    max_offset_px : float, optional
        Largest accepted |u − u_pred| after the common shift; default half the smallest
        predicted spacing, at least 3 px.

    Returns
    -------
    DataFrame
        One row per rod: ``rod, found, u_px, u_pred_px, amplitude, width_px, saturated,
        ambiguous, reason`` (reason "" when found, else "not_found", "occluded",
        "outside_field" or "unidentified"); ``attrs["extra_peaks"]`` counts unmatched
        peaks, ``attrs["shift_px"]`` the common shift.
    """
    n_rods = int(n_rods)
    if n_rods < 1:
        raise InputError(f"n_rods must be >= 1, got {n_rods}")
    if orientation not in (1, -1):
        raise InputError(f"orientation must be +1 or -1, got {orientation!r}")
    pk = peaks.sort_values("u_px", ignore_index=True)
    out = pd.DataFrame({"rod": np.arange(n_rods), "found": False, "u_px": np.nan,
                        "u_pred_px": np.nan, "amplitude": np.nan, "width_px": np.nan,
                        "saturated": False, "ambiguous": False, "reason": "not_found"})
    occ = np.zeros(n_rods, bool) if occluded is None else np.asarray(occluded, bool)
    shift = 0.0
    if predicted_u is None:
        if len(pk) > n_rods:
            pk = pk.loc[np.sort(np.argsort(pk["prominence"].to_numpy())[::-1][:n_rods])]
            pk = pk.reset_index(drop=True)
        if len(pk) < n_rods:               # which rods are missing cannot be told from order
            out["reason"] = "unidentified"
            out.attrs.update(extra_peaks=0, shift_px=0.0, unidentified_peaks=len(pk))
            return out
        pairs = [(i, i if orientation == 1 else n_rods - 1 - i) for i in range(n_rods)]
        extra = len(peaks) - n_rods
    else:
        pred = np.asarray(predicted_u, dtype=float)
        if pred.shape != (n_rods,):
            raise InputError(f"predicted_u must have {n_rods} entries, got shape {pred.shape}")
        out["u_pred_px"] = pred
        inside = np.isfinite(pred)
        if width_px is not None:
            inside &= (pred >= -0.5) & (pred <= width_px - 0.5)
        out.loc[~inside, "reason"] = "outside_field"
        out.loc[inside & occ, "reason"] = "occluded"
        rods = np.flatnonzero(inside)
        rods = rods[np.argsort(pred[rods])]
        qu, pu = pred[rods], pk["u_px"].to_numpy()
        if max_offset_px is None:
            gaps = np.diff(qu)
            gaps = gaps[gaps > 0]
            max_offset_px = max(0.5 * float(gaps.min()), 3.0) if gaps.size else 50.0
        pairs = []
        for _ in range(5):
            new = _align(pu, qu, max_offset_px, shift)
            if new == pairs:
                break
            pairs = new
            if pairs:
                shift = float(np.median([pu[i] - qu[j] for i, j in pairs]))
        pairs = [(i, int(rods[j])) for i, j in pairs]
        extra = len(pk) - len(pairs)
    for i, rod in pairs:
        row = pk.loc[i]
        out.loc[rod, ["found", "u_px", "amplitude", "width_px", "saturated", "ambiguous",
                      "reason"]] = [True, row["u_px"], row["amplitude"], row["width_px"],
                                    bool(row["saturated"]), bool(row["ambiguous"]), ""]
    if predicted_u is not None:
        # a found rod whose predicted neighbour is close, missing or not, may be merged with it
        pred = out["u_pred_px"].to_numpy()
        for rod in range(n_rods):
            if not out.at[rod, "found"]:
                continue
            close = np.abs(pred - pred[rod]) < max(min_separation_px, 1.0)
            close[rod] = False
            if close.any() or occ[rod]:
                out.at[rod, "ambiguous"] = True
    out = out.astype({"found": bool, "saturated": bool, "ambiguous": bool})
    out.attrs.update(extra_peaks=int(max(extra, 0)), shift_px=shift)
    return out


def detect_image(path_or_array, n_rods: int, *, predicted_u=None, orientation: int = +1,
                 estimator: str = "centroid", saturation_level: float | None = None,
                 occluded=None, **detect_kw) -> pd.DataFrame:
    """Per-rod centres of one line image: :func:`detect_line` then :func:`match_rods`.

    Parameters
    ----------
    path_or_array : str, Path, ndarray (rows, W) or (W,), or LineImage
    n_rods : int
    predicted_u, orientation, occluded :
        See :func:`match_rods`.
    estimator, saturation_level, **detect_kw :
        See :func:`detect_line`.

    Returns
    -------
    DataFrame
        As :func:`match_rods`.
    """
    img = path_or_array
    if isinstance(img, str | Path):
        img = load_line_image(img, saturation_level)
    width = (img.pixels if isinstance(img, LineImage) else np.asarray(img)).shape[-1]
    peaks = detect_line(img, None, estimator, saturation_level=saturation_level, **detect_kw)
    return match_rods(peaks, n_rods, predicted_u, orientation, width_px=width, occluded=occluded,
                      min_separation_px=detect_kw.get("min_separation_px", 6.0))


# -- a directory of rendered or grabbed images --------------------------------------------
_IMAGE_RE = re.compile(r"^cam(\d+)_t(\d+)\.(png|tif|tiff)$", re.IGNORECASE)
_CAMERA_KEYS = ("id", "alpha_px", "u0_px", "theta_deg", "tx_mm", "tz_mm", "k0", "k1", "k2")


def read_targets(path) -> pd.DataFrame:
    """``targets.csv``: the coordinate-map positions ``translation, rod, X_w, Y_w`` (mm).

    Raises
    ------
    InputError
        Missing file, missing columns, non-numeric / non-finite / negative indices or
        duplicated (translation, rod) pairs.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file (the coordinate map positions)")
    try:
        df = pd.read_csv(path, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a readable CSV file ({str(exc).splitlines()[0]})") from None
    df.columns = [str(c).strip() for c in df.columns]
    need = ("translation", "rod", "X_w", "Y_w")
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}; "
                         f"need {', '.join(need)}, found {', '.join(df.columns)}")
    if df.empty:
        raise InputError(f"{path}: no target positions")
    for c in need:
        v = pd.to_numeric(df[c], errors="coerce")
        bad = ~np.isfinite(v.to_numpy(dtype=float))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{path} line {i + 2}: column {c!r} must be a finite number, "
                             f"got {df[c].iloc[i]!r}")
        if c in ("translation", "rod"):
            if ((v % 1) != 0).any() or (v < 0).any():
                i = int(np.flatnonzero(((v % 1) != 0) | (v < 0))[0])
                raise InputError(f"{path} line {i + 2}: {c!r} must be an integer >= 0, "
                                 f"got {df[c].iloc[i]!r}")
            df[c] = v.astype(int)
        else:
            df[c] = v.astype(float)
    dup = df.duplicated(["translation", "rod"])
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise InputError(f"{path} line {i + 2}: duplicated translation {df['translation'][i]}, "
                         f"rod {df['rod'][i]}")
    return df[list(need)].sort_values(["translation", "rod"], ignore_index=True)


def read_rig_cameras(path) -> dict[int, CameraParams]:
    """Nominal cameras of ``rig.json`` (the model-file format), keyed by camera id."""
    try:
        from .modelfile import load_cameras  # helper A's reader, when present
    except ImportError:
        load_cameras = None
    if load_cameras is not None:
        cams = load_cameras(path)
        return {int(c.id): c for c in cams}
    try:
        doc = json.loads(Path(path).read_text())
        entries = doc["cameras"]
        cams = {}
        for e in entries:
            kw = {k: e[k] for k in _CAMERA_KEYS}
            if "width_px" in e:
                kw["width_px"] = int(e["width_px"])
            cams[int(e["id"])] = CameraParams(**kw)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: cannot read the cameras ({type(exc).__name__}: {exc})") from None
    return cams


def _manifest_saturation(directory: Path) -> float | None:
    # the renderer records the ADC bit depth of its sensor; a 12-bit image sits in a 16-bit PNG
    try:
        doc = json.loads((directory / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    stack = [doc]
    while stack:
        d = stack.pop()
        if isinstance(d, dict):
            sensor = d.get("sensor")
            if isinstance(sensor, dict) and isinstance(sensor.get("bit_depth"), int):
                return float(2 ** sensor["bit_depth"] - 1)
            stack.extend(d.values())
        elif isinstance(d, list):
            stack.extend(d)
    return None


def occluded_rods(cam: CameraParams, X_w, Y_w, rod_diameter_mm: float) -> np.ndarray:
    """Rods whose silhouette, seen from ``cam``, overlaps that of a nearer rod, shape (N,)."""
    X_w, Y_w = np.asarray(X_w, float), np.asarray(Y_w, float)
    C = cam.center_w_mm
    d = np.stack([X_w - C[0], Y_w - C[1]], axis=1)
    L = np.linalg.norm(d, axis=1)
    ang = np.arctan2(d[:, 1], d[:, 0])
    rad = np.arcsin(np.clip(0.5 * rod_diameter_mm / L, 0, 1))
    sep = np.abs((ang[:, None] - ang[None, :] + np.pi) % (2 * np.pi) - np.pi)
    hit = (sep < rad[:, None] + rad[None, :]) & (L[None, :] < L[:, None])
    return hit.any(axis=1)


def detect_directory(directory, *, estimator: str = "centroid",
                     orientation: dict[int, int] | None = None,
                     saturation_level: float | None = None, rod_diameter_mm: float = 10.0,
                     keep_flagged: bool = False, **detect_kw):
    """Observations from a directory of line images ``camK_tNN.png`` and ``targets.csv``.

    Parameters
    ----------
    directory : str or Path
        Layout of ``linescan render`` (see the team brief / ``docs/detection.md``).
    estimator : {"centroid", "gaussian", "parabola"}
    orientation : dict {camera id: +1 or -1}, optional
        Rod order along each camera's line (see :func:`match_rods`); required for every
        camera when there is no ``rig.json``, and then overrides nothing else.
    saturation_level : float, optional
        Clipping level in DN; default from ``manifest.json``'s sensor bit depth, else the
        file's sample type.
    rod_diameter_mm : float
        With ``rig.json``: predicts occlusions, and maxima closer than the largest
        apparent rod diameter (and than 0.8 × the smallest predicted spacing) are
        grouped into one spot (``group_px`` of :func:`detect_line`, unless given).
    keep_flagged : bool
        Also output saturated and ambiguous rods (default: report them, leave them out).

    Returns
    -------
    obs : DataFrame
        ``camera, translation, rod, X_w, Y_w, u`` (mm, px; ``docs/conventions.md``).
    report : DataFrame
        ``camera, translation, rod, image, problem, detail``, one row per problem
        (rod −1 for a problem of the whole image).
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(f"{directory}: no such directory")
    targets = read_targets(directory / "targets.csv")
    images: dict[tuple[int, int], Path] = {}
    for f in sorted(directory.iterdir()):
        m = _IMAGE_RE.match(f.name)
        if not m:
            continue
        key = (int(m.group(1)), int(m.group(2)))
        if key in images:
            raise InputError(f"{directory}: two images for camera {key[0]}, translation "
                             f"{key[1]}: {images[key].name} and {f.name}")
        images[key] = f
    if not images:
        raise InputError(f"{directory}: no line images named camK_tNN.png (or .tif)")
    rig = directory / "rig.json"
    cams = read_rig_cameras(rig) if rig.is_file() else {}
    cam_ids = sorted({k for k, _ in images} | set(cams))
    for k in cam_ids:
        if k not in (1, 2):
            raise InputError(f"{directory}: camera {k} in the image names; cameras are 1 and 2")
        if k not in cams and (orientation is None or k not in orientation):
            raise InputError(f"{directory}: no rig.json to orient camera {k}'s rod order; "
                             f"give an orientation for it (e.g. --orientation 1:+1,2:-1)")
    translations = sorted(targets["translation"].unique())
    for k, t in images:
        if t not in translations:
            raise InputError(f"{images[(k, t)].name}: translation {t} is not in targets.csv")
    for k in cam_ids:
        for t in translations:
            if (k, t) not in images:
                raise InputError(f"{directory}: missing image cam{k}_t{t:02d}.png "
                                 f"(translation {t} is in targets.csv)")
    level = saturation_level if saturation_level is not None else _manifest_saturation(directory)
    obs, report = [], []
    for k in cam_ids:
        cam = cams.get(k)
        for t in translations:
            tg = targets[targets["translation"] == t].reset_index(drop=True)
            n_rods = int(tg["rod"].max()) + 1
            X = np.full(n_rods, np.nan)
            Y = np.full(n_rods, np.nan)
            X[tg["rod"]], Y[tg["rod"]] = tg["X_w"], tg["Y_w"]
            img = load_line_image(images[(k, t)], level)
            pred = occ = None
            if cam is not None:
                if img.pixels.shape[1] != cam.width_px:
                    raise ImageError(f"{images[(k, t)]}: {img.pixels.shape[1]} px wide, but "
                                     f"rig.json gives camera {k} {cam.width_px} px")
                pred = project(cam, X, Y)
                _, Z_c = camera_coords(cam, X, Y)
                pred[~(Z_c > 0)] = np.nan
                occ = occluded_rods(cam, X, Y, rod_diameter_mm)
            kw = dict(detect_kw)
            if cam is not None and "group_px" not in kw:
                # humps closer than a rod's apparent diameter belong to one rod
                with np.errstate(divide="ignore", invalid="ignore"):
                    diam = cam.alpha_px * rod_diameter_mm / Z_c
                diam = diam[np.isfinite(diam) & (diam > 0)]
                gaps = np.diff(np.sort(pred[np.isfinite(pred)]))
                kw["group_px"] = min(float(diam.max()) if diam.size else 0.0,
                                     0.8 * float(gaps.min()) if gaps.size else np.inf)
            res = detect_image(img, n_rods, predicted_u=pred, estimator=estimator,
                               orientation=(orientation or {}).get(k, 1), occluded=occ, **kw)
            name = images[(k, t)].name
            for extra in ("extra_peaks", "unidentified_peaks"):
                if res.attrs.get(extra):
                    detail = (f"{res.attrs[extra]} peak(s) not matched to a rod" if
                              extra == "extra_peaks" else f"only {res.attrs[extra]} of {n_rods}"
                              " peaks and no predicted positions: rods not identified")
                    report.append((k, t, -1, name, extra.replace("_peaks", ""), detail))
            listed = set(tg["rod"])
            for r in res.itertuples():
                if r.rod not in listed:
                    continue
                if not r.found:
                    if r.reason != "unidentified":
                        report.append((k, t, r.rod, name, "missing", r.reason))
                    continue
                for flag in ("saturated", "ambiguous"):
                    if getattr(r, flag):
                        report.append((k, t, r.rod, name, flag, f"u = {r.u_px:.2f} px"))
                if keep_flagged or not (r.saturated or r.ambiguous):
                    obs.append((k, t, r.rod, X[r.rod], Y[r.rod], r.u_px))
    obs_df = pd.DataFrame(obs, columns=["camera", "translation", "rod", "X_w", "Y_w", "u"])
    rep_df = pd.DataFrame(report, columns=["camera", "translation", "rod", "image", "problem",
                                           "detail"])
    return obs_df, rep_df
