"""A physical model of the detected rod centre: what the detector reports vs the rod's axis.

SYNOPSIS::

    from calib.lasers import read_illumination
    from calib.rod_bias import predict_image, predict_profile
    ill = read_illumination("scenes/default.toml")
    res = predict_image(cam, X_w_mm, Y_w_mm, ill)   # all rods of one image, (N,) each
    res.bias_px                                     # detected u - projection of the axis, px
    lo, profile = predict_profile(cam, X_w_mm, Y_w_mm, ill)   # predicted line, pixels lo...
    res = predict_images(cam, X_w_mm, Y_w_mm, image_labels, ill)   # many images, one call

The camera (Eq. 1-9, :class:`calib.model.CameraParams`) sees the surface of each rod,
not its axis. For every rod of one image the model builds the line profile that the
camera records and runs the detector's own code on it (:func:`calib.detect.detect_line`,
then :func:`calib.rod_matching.match_rods` with the axes' projections as predictions),
exactly as ``linescan detect`` does on an image. It follows the renderer's physics
(``docs/rendering.md``; the mechanism and the measured agreement: ``docs/detection.md``,
"A model of the detected centre"):

* rods are circles of ``rod_diameter_mm`` in the viewing plane ``Z_w = 0`` (rods standing
  upright, sheets horizontal; camera and laser tilts are not modelled);
* a surface point of normal ``n`` is **seen** when it faces the camera (the arc within
  ``acos(R / distance)`` of the direction to the projection centre) and the segment to the
  projection centre passes no other rod;
* it is **lit** by a laser when it faces it, lies in its fan, and the segment to the laser
  passes no other rod (neighbour shadowing). Its irradiance is the projector's law
  ``power d² / (z² cos a) · n·l`` (``z`` the depth along the laser's aim, ``a`` the angle
  from the aim, ``d`` the aim distance); the radiance of the Lambertian surface is that
  times ``1/π`` (the reflectance only scales the profile); a glossy finish
  (``ill.surface``: ``plastic`` or ``metal``) multiplies it by the BRDF of
  :func:`calib.microfacet.brdf` instead (GGX lobe, Smith shadowing, Fresnel; with the
  same neighbour shadowing and occlusion);
* the pixel integrates across the line over its height ``|Y| <= Z_c / (2 alpha)``; a
  sheet ``thickness · z / d`` thick at height ``offset_mm`` lights the overlapping part
  (a ``gaussian`` sheet: its profile integrated over that height,
  :func:`calib.beam_profile.band_irradiance`);
* along the line, the radiance is blurred by the Gaussian PSF ``psf_sigma_px`` and
  integrated over each pixel ``[i - 1/2, i + 1/2]`` (kernel ``box ⊛ Gaussian``, exact).

The visible arc of each rod is integrated in its surface angle (midpoint rule, ``n_arc``
samples), with the Jacobian ``dv/dφ`` of Eq. 2, 7, 8 (:mod:`calib.projection`), so the
limb needs no special care. The sampling lives in :mod:`calib.rod_radiance`, the pixel
kernel in :mod:`calib.pixel_response` (both compiled: ``tests/test_rod_radiance.py``); the
spot rule and the detector on the predicted line here (compiled, :mod:`calib.spot_rule`,
for the centroid on matte rods, :mod:`calib.line_kernel` on glossy ones: the same bits,
``tests/test_bias_speed.py``, ``tests/test_line_kernel.py``).
Units and frames: ``docs/conventions.md``.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np
from scipy import signal

from .detect import (
    detect_line,
    estimate_centre,
    neighbour_flag,
    spot_window,
    valley_index,
    wide_spots,
    window_threshold,
)
from .detector_params import DEFAULT_DETECTOR, DetectorParams
from .errors import InputError
from .lasers import Illumination
from .line_kernel import line_spots
from .model import CameraParams, project
from .pixel_response import pixel_taps
from .rod_matching import group_px_for, match_arrays, match_rods, occluded_rods
from .rod_radiance import N_ARC, surface_samples
from .spot_rule import DECLINED, OK, spot_rule_images

__all__ = ["CROP_MARGIN_PX", "FAR_PX", "LINE_KERNEL", "SPOT_KERNEL", "N_ARC", "ImageBias",
           "detect_profile", "predict_image", "predict_images", "predict_profile"]

#: Zero pixels kept each side of the rods before detection: over half the detector's
#: background window (101 px) plus its mask dilation, so the crop changes nothing it computes.
CROP_MARGIN_PX = 64
#: The fast path's spot rule runs compiled (:mod:`calib.spot_rule`, the same bits) for the
#: centroid on matte rods; False: the Python rule of every image (the tests compare them).
SPOT_KERNEL = True
#: The fast path's detector on a predicted line (glossy rods, matte images the spot rule
#: declines) runs compiled (:mod:`calib.line_kernel`, the same bits; False: the detector).
LINE_KERNEL = True
#: Samples further than this from the sensor's centre are dropped, px (our choice: 500 widths,
#: beyond any pixel's reach; a rod nearly in a camera's plane, u ~ 1e11 px, has no spot).
FAR_PX = 1e6


def _samples_on_line(cam, v, w):
    return np.isfinite(v) & (w > 0) & (np.abs(v - 0.5 * cam.width_px) < FAR_PX)


class ImageBias(NamedTuple):
    """Per-rod prediction for one image; arrays of shape (N,), px."""

    u_axis_px: np.ndarray       # projection of the rod axis (Eq. 2, 7, 8)
    u_detected_px: np.ndarray   # what the detector reports on the predicted profile (NaN: none)
    bias_px: np.ndarray         # u_detected - u_axis
    found: np.ndarray           # bool: a spot was matched to the rod
    ambiguous: np.ndarray       # bool: the detector would flag it (close, merged, occluded, ...)


def _bin(start, idx, vals, rod, n: int, per_rod: bool):
    # (lo, profile) of one image from its samples' taps (rod: 0..n-1 within the image)
    lo = int(start.min())
    size = int(idx.max()) - lo + 1
    if not per_rod:
        return lo, np.bincount((idx - lo).ravel(), vals.ravel(), minlength=size)
    flat = (rod[:, None] * size + idx - lo).ravel()
    return lo, np.bincount(flat, vals.ravel(), minlength=n * size).reshape(n, size)


def predict_profile(cam: CameraParams, X_w, Y_w, ill: Illumination, n_arc: int = N_ARC,
                    per_rod: bool = False):
    """Predicted line profile (radiance per pixel, up to the reflectance) around the rods.

    Returns
    -------
    lo : int
        Index of the first pixel of ``profile`` (may be negative or past the sensor).
    profile : ndarray, shape (M,), or (N, M) with ``per_rod`` (each rod's own share)
    """
    v, w, rod = surface_samples(cam, X_w, Y_w, ill, n_arc)
    good = _samples_on_line(cam, v, w)
    n = len(np.atleast_1d(X_w))
    if not good.any():
        return 0, np.zeros((n, 0) if per_rod else 0)
    start, idx, vals = pixel_taps(v[good], w[good], ill.psf_sigma_px)
    return _bin(start, idx, vals, rod[good], n, per_rod)


def detect_profile(cam: CameraParams, line, X_w, Y_w, rod_diameter_mm: float,
                   estimator: str = "centroid", offset_px: int = 0,
                   params: DetectorParams = DEFAULT_DETECTOR):
    """Per-rod detection on one line (a rendered or a predicted one), as ``linescan detect``:
    :func:`calib.detect.detect_line` with :func:`calib.rod_matching.group_px_for`, then
    :func:`calib.rod_matching.match_rods` against the axes' projections, with the
    predicted occlusions. ``offset_px`` is the pixel index of ``line[0]``; ``params``: the
    detector's (:mod:`calib.detector_params`).

    Returns
    -------
    DataFrame of :func:`calib.rod_matching.match_rods` (``u_px`` in sensor pixels).
    """
    X_w, Y_w = np.asarray(X_w, float), np.asarray(Y_w, float)
    pred = project(cam, X_w, Y_w)
    occ = occluded_rods(cam, X_w, Y_w, rod_diameter_mm) if len(X_w) > 1 else None
    group = group_px_for(cam, X_w, Y_w, rod_diameter_mm)
    if np.ndim(group) != 0:                       # to the line's own pixel index
        group = (group[0] - offset_px, group[1])
    peaks = detect_line(np.asarray(line, float), None, estimator, group_px=group, params=params)
    peaks[["u_px", "window_lo", "window_hi"]] += offset_px   # sensor pixels, as predictions
    return match_rods(peaks, len(X_w), pred, width_px=cam.width_px, occluded=occ, params=params)


def _detect_compiled(cam, line, X_w, Y_w, rod_diameter_mm, offset_px, params, occ=None):
    # detect_profile's (u_px, found, ambiguous) per rod with detect_line compiled
    # (calib.line_kernel) and match_rods on arrays; None where the kernel declines
    X_w, Y_w = np.asarray(X_w, float), np.asarray(Y_w, float)
    pred = project(cam, X_w, Y_w)
    group = group_px_for(cam, X_w, Y_w, rod_diameter_mm, pred)
    gu, gv = ((np.zeros(1), np.full(1, float(group))) if np.ndim(group) == 0 else
              (group[0] - offset_px, group[1]))
    spots = line_spots(line, gu, gv, params) if line.size >= 3 else None
    if spots is None:
        return None
    n = spots.u_px.size
    nan = np.full(n, np.nan)                          # (read only by match_arrays)
    arr = {"u_px": spots.u_px + offset_px, "amplitude": nan, "width_px": nan,
           "saturated": np.zeros(n, bool), "ambiguous": spots.ambiguous,
           "window_lo": spots.window_lo + offset_px, "window_hi": spots.window_hi + offset_px}
    if occ is None and len(X_w) > 1:
        occ = occluded_rods(cam, X_w, Y_w, rod_diameter_mm)
    col = match_arrays(arr, len(X_w), pred, width_px=cam.width_px, occluded=occ,
                       params=params)[0]
    return col["u_px"], col["found"], col["ambiguous"]


def _spot_centres(lo, own, u_axis, cam, X_w, Y_w, ill, params, occ=None):
    # The window and flag rules of calib.detect.detect_line (its own functions) on a
    # noise-free line, one spot per rod, then the detector's own estimator on it.
    prof = own.sum(axis=0)
    n = len(own)
    u = np.full(n, np.nan)
    amb = np.zeros(n, bool)
    has = own.max(axis=1, initial=0.0) > 0
    peak = np.where(has, np.argmax(prof * (own > 0), axis=1), -1)
    order = [j for j in np.argsort(peak) if has[j]]
    if occ is None:                   # occluded_rods of this image, unless given
        occ = occluded_rods(cam, X_w, Y_w, ill.rod_diameter_mm) if n > 1 else np.zeros(n, bool)
    W = prof.size
    # per pair of neighbouring spots (both calls are symmetric in the two): the valley
    # between them, which limits both windows, and whether they are close or merged
    pk = [int(peak[j]) for j in order]
    valley = [valley_index(prof, pk[k], pk[k + 1]) for k in range(len(pk) - 1)]
    pair_flag = [bool(neighbour_flag(prof, pk[k], pk[k + 1], params))
                 for k in range(len(pk) - 1)]
    for k, j in enumerate(order):
        i = peak[j]
        h = prof[i]
        t = window_threshold(0.0, h, params)          # noise-free: the relative threshold
        sup = np.flatnonzero(own[j] >= t)
        if sup.size == 0 or sup[-1] - sup[0] + 1 != sup.size:     # not one run of pixels
            # a sliver under a neighbour's spot, or humps split by a dark gap: whether the
            # detector finds or groups them is the detector's call (the caller runs it)
            return None
        a, b = int(sup[0]), int(sup[-1])
        if not a <= i <= b:
            # the line's maximum over this rod's faint tail is a neighbour's spot (a rod
            # half out of a laser sheet beside a bright one): the detector's call too
            return None
        lim_lo = valley[k - 1] if k > 0 else 0
        lim_hi = valley[k] if k < len(order) - 1 else W - 1
        a, b = spot_window(prof, max(a, lim_lo), min(b, lim_hi), lim_lo, lim_hi, t,
                           params.window_margin_px)
        if a > b:
            return None
        u[j] = lo + estimate_centre(prof[a:b + 1], np.arange(a, b + 1), ill.estimator, i - a)
        amb[j] = (k > 0 and pair_flag[k - 1]) or (k < len(order) - 1 and pair_flag[k])
        if lo + a <= 0 or lo + b >= cam.width_px - 1:
            amb[j] = True
    if len(order) >= 3:               # two spots merged into one maximum ("wide")
        with warnings.catch_warnings():   # a zero-width sliver: width 0, never "wide"
            warnings.filterwarnings("ignore", message="some peaks have a (prominence|width) of 0")
            fwhm = signal.peak_widths(prof, peak[order], rel_height=0.5)[0]
        amb[np.asarray(order)] |= wide_spots(fwhm, params)
    gaps = np.abs(u_axis[:, None] - u_axis[None, :]) + np.diag(np.full(n, np.inf))
    amb |= occ | (gaps.min(axis=1, initial=np.inf) < params.min_separation_px)
    return u, has & np.isfinite(u), amb


def predict_image(cam: CameraParams, X_w, Y_w, ill: Illumination, n_arc: int = N_ARC,
                  path: str = "fast", params: DetectorParams = DEFAULT_DETECTOR) -> ImageBias:
    """Predicted detection bias of every rod of one image (one camera, one placement).

    Parameters
    ----------
    cam : CameraParams
        The current estimate of the camera (Eq. 1-9).
    X_w, Y_w : array-like, shape (N,)
        All rods standing in that image (each rod shades and hides the others), mm.
    ill : Illumination
        Lasers, rod diameter, PSF, estimator.
    n_arc : int
        Surface samples per rod.
    path : {"fast", "detect"}
        ``"detect"``: the whole detector on the predicted line (:func:`detect_profile`:
        ``detect_line`` then ``match_rods``, ~20 ms per image). ``"fast"`` (default):
        each rod's spot window by ``detect_line``'s rule on the noise-free line, then
        the detector's own estimator (:func:`calib.detect.estimate_centre`); an image
        where a rod's spot is split by a dark gap (two humps: whether the detector
        groups them depends on its peak finder) goes the ``"detect"`` way. Both agree
        to ~1e-12 px (centroid) on the validation images (``tests/test_rod_bias.py``).
        A glossy finish (``ill.surface`` not matte) always runs the detector, compiled
        (:data:`LINE_KERNEL`): its glints and bright neighbours' tails are where the fast
        rule and the detector part (up to pixels, on 3 of 464 validation images).
    params : DetectorParams
        The detector's parameters (:mod:`calib.detector_params`), on both paths.

    Returns
    -------
    ImageBias
        ``bias_px = u_detected - u_axis`` (NaN where the detector finds no spot for the rod).
    """
    X_w, Y_w = _check_rods(X_w, Y_w)
    return predict_images(cam, X_w, Y_w, np.zeros(len(X_w), int), ill, n_arc, path, params)


def _check_rods(X_w, Y_w):
    X_w = np.atleast_1d(np.asarray(X_w, float))
    Y_w = np.atleast_1d(np.asarray(Y_w, float))
    if X_w.shape != Y_w.shape or X_w.ndim != 1 or not np.all(np.isfinite(X_w) & np.isfinite(Y_w)):
        raise InputError("rod positions must be two finite 1-D arrays of equal length")
    return X_w, Y_w


def predict_images(cam: CameraParams, X_w, Y_w, image, ill: Illumination, n_arc: int = N_ARC,
                   path: str = "fast", params: DetectorParams = DEFAULT_DETECTOR) -> ImageBias:
    """:func:`predict_image` of many images of one camera in one call (a calibration's
    placements): the surface of all their rods is sampled and spread over the pixels at
    once, then each image's line is detected on its own. Each rod's result is that of
    ``predict_image(cam, X_w[image == i], Y_w[image == i], ...)`` for its image ``i``.

    Parameters
    ----------
    X_w, Y_w : array-like, shape (N,)
        Every rod of every image, mm.
    image : array-like of int, shape (N,)
        The image each rod stands in (rods of one image shade and hide each other).
    ill, n_arc, path, params :
        As :func:`predict_image`.

    Returns
    -------
    ImageBias
        Arrays of shape (N,), in the order of ``X_w``.
    """
    X_w, Y_w = _check_rods(X_w, Y_w)
    image = np.asarray(image).ravel()
    if image.shape != X_w.shape:
        raise InputError("image must hold one label per rod")
    if path not in ("fast", "detect"):
        raise InputError(f"path must be 'fast' or 'detect', got {path!r}")
    order = np.argsort(image, kind="stable")          # each image's rods together
    Xs, Ys, img = X_w[order], Y_w[order], image[order]
    _, first = np.unique(img, return_index=True)
    bounds = np.append(first, len(img))
    v, w, rod = surface_samples(cam, Xs, Ys, ill, n_arc, image=img)
    good = _samples_on_line(cam, v, w)
    rod = rod[good]
    start, idx, vals = pixel_taps(v[good], w[good], ill.psf_sigma_px)
    u_axis = project(cam, Xs, Ys)
    size = np.diff(bounds)
    occ = None            # images of one size: their occlusions in one call (leading dim)
    if size.size > 1 and size.min() == size.max() > 1:
        occ = occluded_rods(cam, Xs.reshape(size.size, -1), Ys.reshape(size.size, -1),
                            ill.rod_diameter_mm).ravel()
    if path == "fast" and ill.surface.is_matte and ill.estimator == "centroid" and SPOT_KERNEL:
        cols = _compiled_rule(cam, Xs, Ys, ill, start, idx, vals, rod, bounds, u_axis, occ,
                              params)
    else:
        cols = _python_rule(cam, Xs, Ys, ill, start, idx, vals, rod, bounds, u_axis, occ,
                            path, params, np.arange(len(bounds) - 1))
    out = [np.empty_like(c) for c in cols]
    for o, c in zip(out, cols):
        o[order] = c
    return ImageBias(*out)


def _compiled_rule(cam, Xs, Ys, ill, start, idx, vals, rod, bounds, u_axis, occ, params):
    # calib.spot_rule on every image at once; the images it declines as _python_rule
    rule = spot_rule_images(idx, vals, rod, bounds, u_axis, cam.width_px, params)
    amb = rule.ambiguous.copy()
    for g in np.flatnonzero((rule.status == OK) & (np.diff(bounds) > 1)):
        r0, r1 = bounds[g], bounds[g + 1]
        amb[r0:r1] |= (occluded_rods(cam, Xs[r0:r1], Ys[r0:r1], ill.rod_diameter_mm)
                       if occ is None else occ[r0:r1])
    cols = [u_axis, rule.u_px, rule.u_px - u_axis, rule.has & np.isfinite(rule.u_px), amb]
    declined = np.flatnonzero(rule.status == DECLINED)
    if declined.size:
        slow = _python_rule(cam, Xs, Ys, ill, start, idx, vals, rod, bounds, u_axis, occ,
                            "fast", params, declined)
        for g in declined:
            r0, r1 = bounds[g], bounds[g + 1]
            for col, val in zip(cols, slow):
                col[r0:r1] = val[r0:r1]
    return cols


def _python_rule(cam, Xs, Ys, ill, start, idx, vals, rod, bounds, u_axis, occ, path, params,
                 which):
    # _from_profile of the images ``which``: columns of ImageBias over all rods (only the
    # rods of those images filled)
    cols = [np.empty(len(Xs)) for _ in range(3)] + [np.empty(len(Xs), bool) for _ in range(2)]
    for g in which:
        r0, r1 = bounds[g], bounds[g + 1]
        s0, s1 = np.searchsorted(rod, (r0, r1))
        n = int(r1 - r0)
        lo, own = ((0, np.zeros((n, 0))) if s0 == s1 else
                   _bin(start[s0:s1], idx[s0:s1], vals[s0:s1], rod[s0:s1] - r0, n, True))
        res = _from_profile(cam, Xs[r0:r1], Ys[r0:r1], ill, lo, own, u_axis[r0:r1], path,
                            params, None if occ is None else occ[r0:r1])
        for col, val in zip(cols, res):
            col[r0:r1] = val
    return cols


def _from_profile(cam, X_w, Y_w, ill, lo, own, u_axis, path, params, occ=None):
    # predict_image on one image whose per-rod profile (lo, own) is known
    n = len(X_w)
    nan = np.full(n, np.nan)
    if own.size == 0 or own.max() <= 0:
        return ImageBias(u_axis, nan, nan, np.zeros(n, bool), np.zeros(n, bool))
    if path == "fast" and ill.surface.is_matte:      # glossy rods: always the detector
        fast = _spot_centres(lo, own, u_axis, cam, X_w, Y_w, ill, params, occ)
        if fast is not None:
            u, found, amb = fast
            return ImageBias(u_axis, u, u - u_axis, found, amb)
    prof = own.sum(axis=0)
    a = max(lo - CROP_MARGIN_PX, 0)
    b = min(lo + prof.size + CROP_MARGIN_PX, cam.width_px)
    if a >= b:
        return ImageBias(u_axis, nan, nan, np.zeros(n, bool), np.zeros(n, bool))
    line = np.zeros(b - a)
    i0, i1 = max(lo, a), min(lo + prof.size, b)
    line[i0 - a:i1 - a] = prof[i0 - lo:i1 - lo]
    if path == "fast" and ill.estimator == "centroid" and LINE_KERNEL:
        fast = _detect_compiled(cam, line, X_w, Y_w, ill.rod_diameter_mm, a, params, occ)
        if fast is not None:
            return ImageBias(u_axis, fast[0], fast[0] - u_axis, fast[1], fast[2])
    res = detect_profile(cam, line, X_w, Y_w, ill.rod_diameter_mm, ill.estimator, a, params)
    u = res["u_px"].to_numpy(float)
    return ImageBias(u_axis, u, u - u_axis, res["found"].to_numpy(bool),
                     res["ambiguous"].to_numpy(bool))
