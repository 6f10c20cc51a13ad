"""Matching the detected spots of a line to the rods of the target.

SYNOPSIS::

    from calib.rod_matching import detect_image, detect_rods, match_rods, occluded_rods
    rods = detect_rods("out/render/cam1_t00.png", cam, X_w_mm, Y_w_mm)  # the detection path
    occ = occluded_rods(cam, X_w_mm, Y_w_mm, rod_diameter_mm=10.0)   # (n_rods,) bool
    rods = detect_image("out/render/cam1_t00.png", n_rods=8, predicted_u_px=u_pred_px,
                        occluded=occ)                               # one row per rod
    rods = match_rods(peaks, n_rods=8, orientation=-1)               # order only

How spots are aligned to rods (with and without predicted positions) is described in
``docs/detection.md`` ("Matching spots to rods"); pixel convention, frames and the
camera parameters in ``docs/conventions.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .defaults import DEFAULT_ROD_DIAMETER_MM
from .detect import detect_line
from .detector_params import DEFAULT_DETECTOR, DetectorParams
from .errors import InputError
from .line_image import LineImage, load_line_image
from .model import CameraParams, camera_coords, project
from .rod_alignment import affine_alignments, shift_alignment, unrivalled

#: Skip the shift-and-scale search where it can only confirm the shift's pairs
#: (:func:`calib.rod_alignment.unrivalled`); off, the search runs always (the same result:
#: ``tests/test_line_kernel.py``).
AFFINE_SHORTCUT = True
ROD_COLUMNS = ("rod", "found", "u_px", "u_pred_px", "amplitude", "width_px", "saturated",
               "ambiguous", "reason", "note")


def match_rods(peaks: pd.DataFrame, n_rods: int, predicted_u_px=None, orientation: int = +1, *,
               width_px: int | None = None, occluded=None, max_offset_px: float | None = None,
               params: DetectorParams = DEFAULT_DETECTOR) -> pd.DataFrame:
    """Assign detected peaks to rods by their order along the line.

    Parameters
    ----------
    peaks : DataFrame
        Output of :func:`calib.detect.detect_line`.
    n_rods : int
        Rods on the target, indexed 0 … n_rods−1.
    predicted_u_px : array-like, shape (n_rods,), optional
        Predicted ``u`` of each rod from a nominal model, px (NaN: behind the camera).
        They set the orientation and say which rods are missing when fewer peaks than
        rods are found (order-preserving alignment with gaps, refined for a common shift,
        and for a shift and a scale: :func:`calib.rod_alignment.affine_alignments`; rods
        that an about equally good assignment labels otherwise are flagged ambiguous,
        note "label").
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
    params : DetectorParams
        The detector's parameters (:mod:`calib.detector_params`); a found rod whose
        predicted neighbour is nearer than ``params.min_separation_px`` is ambiguous.

    Returns
    -------
    DataFrame
        One row per rod: ``rod, found, u_px, u_pred_px, amplitude, width_px, saturated,
        ambiguous, reason, note`` (ambiguous also when another rod's predicted centre lies
        in the spot's estimation window: two rods taken as one; reason "" when found, else
        "not_found", "occluded", "outside_field" or "unidentified"; note: that of the
        matched spot, :func:`calib.detect.detect_line`, "" for a rod not found);
        ``attrs["extra_peaks"]`` counts unmatched peaks, ``attrs["shift_px"]`` the common
        shift (median over the rods under the chosen shift and scale).
    """
    n_rods = int(n_rods)
    if n_rods < 1:
        raise InputError(f"n_rods must be >= 1, got {n_rods}")
    if orientation not in (1, -1):
        raise InputError(f"orientation must be +1 or -1, got {orientation!r}")
    u_pk = peaks["u_px"].to_numpy(float)
    pk = (peaks.reset_index(drop=True) if np.all(u_pk[1:] > u_pk[:-1])   # detect_line's order
          else peaks.sort_values("u_px", ignore_index=True))
    if predicted_u_px is not None:
        return _rod_table(*match_arrays({c: pk[c].to_numpy() for c in pk.columns}, n_rods,
                                        predicted_u_px, width_px=width_px, occluded=occluded,
                                        max_offset_px=max_offset_px, params=params))
    col, reason, note = _empty_columns(n_rods)
    pk = _most_prominent(pk, n_rods)
    arr = {c: pk[c].to_numpy() for c in pk.columns}
    if len(pk) < n_rods:                   # which rods are missing cannot be told from order
        reason[:] = "unidentified"
        return _rod_table(col, reason, note, dict(extra_peaks=0, shift_px=0.0,
                                                  unidentified_peaks=len(pk)))
    pairs = [(i, i if orientation == 1 else n_rods - 1 - i) for i in range(n_rods)]
    _copy_matched(col, reason, note, arr, pairs)
    return _rod_table(col, reason, note, dict(extra_peaks=int(max(len(peaks) - n_rods, 0)),
                                              shift_px=0.0))


def match_arrays(arr: dict, n_rods: int, predicted_u_px, *, width_px: int | None = None,
                 occluded=None, max_offset_px: float | None = None,
                 params: DetectorParams = DEFAULT_DETECTOR):
    """:func:`match_rods` with predictions, on the peaks' columns as arrays: ``arr`` maps
    ``u_px`` (increasing), ``amplitude``, ``width_px``, ``saturated``, ``ambiguous``,
    ``window_lo``, ``window_hi`` (and optionally ``note``) to arrays of shape (m,); the
    other arguments as :func:`match_rods`. Returns ``(col, reason, note, attrs)``: the
    result's columns ``found, u_px, u_pred_px, amplitude, width_px, saturated,
    ambiguous`` (dict of (n_rods,) arrays), ``reason`` and ``note`` ((n_rods,) object)
    and its ``attrs``."""
    n_rods = int(n_rods)
    col, reason, note = _empty_columns(n_rods)
    occ = np.zeros(n_rods, bool) if occluded is None else np.asarray(occluded, bool)
    col["u_pred_px"] = _predictions(predicted_u_px, n_rods)
    rods = _visible_rods(col["u_pred_px"], occ, width_px, reason)
    pairs, shift, moved, unsure = _align_to_predictions(
        arr["u_px"], col["u_pred_px"], rods, max_offset_px, params)
    _copy_matched(col, reason, note, arr, pairs)
    _flag_crowded(col, occ, params), _flag_shared_windows(col, arr, pairs, moved)
    _flag_unsure(col, note, unsure)
    return col, reason, note, dict(extra_peaks=int(max(len(arr["u_px"]) - len(pairs), 0)),
                                   shift_px=shift)


def _empty_columns(n_rods: int):
    # columns as numpy arrays, one DataFrame at the end (per-cell pandas writes dominated)
    col = {"found": np.zeros(n_rods, bool), "u_px": np.full(n_rods, np.nan),
           "u_pred_px": np.full(n_rods, np.nan), "amplitude": np.full(n_rods, np.nan),
           "width_px": np.full(n_rods, np.nan), "saturated": np.zeros(n_rods, bool),
           "ambiguous": np.zeros(n_rods, bool)}
    return col, np.full(n_rods, "not_found", dtype=object), np.full(n_rods, "", dtype=object)


def _most_prominent(pk: pd.DataFrame, n: int) -> pd.DataFrame:
    # the n most prominent peaks, in their order along the line
    if len(pk) <= n:
        return pk
    return pk.loc[np.sort(np.argsort(pk["prominence"].to_numpy())[::-1][:n])].reset_index(drop=True)


def _predictions(predicted_u_px, n_rods: int) -> np.ndarray:
    pred = np.asarray(predicted_u_px, dtype=float)
    if pred.shape != (n_rods,):
        raise InputError(f"predicted_u_px must have {n_rods} entries, got shape {pred.shape}")
    return pred.copy()


def _visible_rods(pred, occ, width_px, reason) -> np.ndarray:
    # rods predicted on the sensor, sorted by predicted u; the others' reason is set
    inside = np.isfinite(pred)
    if width_px is not None:
        inside &= (pred >= -0.5) & (pred <= width_px - 0.5)
    reason[~inside] = "outside_field"
    reason[inside & occ] = "occluded"
    rods = np.flatnonzero(inside)
    return rods[np.argsort(pred[rods])]


def _align_to_predictions(pu, pred, rods, max_offset_px, params):
    # (peak, rod) pairs, the predictions moved onto the spots (px, per rod) and the rods
    # labelled otherwise by an about equally good assignment (docs/detection.md)
    qu = pred[rods]
    if max_offset_px is None:
        gaps = np.diff(qu)
        gaps = gaps[gaps > 0]
        max_offset_px = max(0.5 * float(gaps.min()), 3.0) if gaps.size else 50.0
    pairs, shift = shift_alignment(pu, qu, max_offset_px)   # in order, for a common shift
    moved, unsure = pred + shift, []
    if AFFINE_SHORTCUT and unrivalled(pu, qu, pairs, max_offset_px, params):
        return [(i, int(rods[j])) for i, j in pairs], shift, moved, unsure   # (same result)
    alts = affine_alignments(pu, qu, max_offset_px, params, pairs)   # ... shift and scale
    if alts and alts[0][1] != pairs:
        _, pairs, a, b = alts[0]
        moved = a + b * pred
        shift = float(np.median(moved[rods] - qu))
    for cost, alt, _, _ in alts[1:]:
        if cost - alts[0][0] < params.match_ambiguity_px ** 2:
            unsure += [int(rods[j]) for i, j in set(pairs) - set(alt)]
    return [(i, int(rods[j])) for i, j in pairs], shift, moved, unsure


def _copy_matched(col, reason, note, arr, pairs) -> None:
    # arr: the peaks' columns as arrays
    if not pairs:
        return
    i_pk, i_rod = (np.array(v) for v in zip(*pairs))
    col["found"][i_rod] = True
    for c in ("u_px", "amplitude", "width_px"):
        col[c][i_rod] = np.asarray(arr[c], float)[i_pk]
    for c in ("saturated", "ambiguous"):
        col[c][i_rod] = np.asarray(arr[c], bool)[i_pk]
    reason[i_rod] = ""
    if "note" in arr:
        note[i_rod] = np.asarray(arr["note"], object)[i_pk]


def _flag_crowded(col, occ, params) -> None:
    # a found rod whose predicted neighbour is close, missing or not, may be merged with it
    pred = col["u_pred_px"]
    close = np.abs(pred[:, None] - pred[None, :]) < max(params.min_separation_px, 1.0)
    np.fill_diagonal(close, False)
    col["ambiguous"][col["found"] & (close.any(axis=1) | occ)] = True


def _flag_unsure(col, note, unsure) -> None:
    # rods that an about equally good assignment labels otherwise: flagged, not guessed
    for rod in unsure:
        col["ambiguous"][rod] = True
        note[rod] = f"{note[rod]};label" if note[rod] else "label"


def _flag_shared_windows(col, arr, pairs, moved) -> None:
    # a spot whose estimation window holds another rod's predicted centre is two rods
    # taken as one (the window never runs past the valley towards a neighbour)
    if not pairs or not {"window_lo", "window_hi"} <= set(arr):
        return
    lo, hi = np.asarray(arr["window_lo"], float), np.asarray(arr["window_hi"], float)
    i, rod = np.array(pairs).T
    inside = (moved[None, :] >= lo[i, None] - 0.5) & (moved[None, :] <= hi[i, None] + 0.5)
    inside[np.arange(rod.size), rod] = False
    col["ambiguous"][rod[inside.any(axis=1)]] = True


def _rod_table(col: dict, reason, note, attrs: dict) -> pd.DataFrame:
    out = pd.DataFrame({"rod": np.arange(len(reason)), **col, "reason": reason, "note": note})
    out.attrs.update(attrs)
    return out


def detect_image(path_or_array, n_rods: int, *, predicted_u_px=None, orientation: int = +1,
                 estimator: str = "centroid", saturation_level: float | None = None,
                 occluded=None, group_px=0.0,
                 params: DetectorParams = DEFAULT_DETECTOR) -> pd.DataFrame:
    """Per-rod centres of one line image: :func:`~calib.detect.detect_line` then :func:`match_rods`.

    Parameters
    ----------
    path_or_array : str, Path, ndarray (rows, W) or (W,), or LineImage
    n_rods : int
    predicted_u_px, orientation, occluded :
        See :func:`match_rods`.
    estimator, saturation_level, group_px, params :
        See :func:`calib.detect.detect_line` (``params`` goes to both functions).

    Returns
    -------
    DataFrame
        As :func:`match_rods`.
    """
    img = path_or_array
    if isinstance(img, str | Path):
        img = load_line_image(img, saturation_level)
    width = (img.pixels if isinstance(img, LineImage) else np.asarray(img)).shape[-1]
    peaks = detect_line(img, None, estimator, saturation_level=saturation_level,
                        group_px=group_px, params=params)
    return match_rods(peaks, n_rods, predicted_u_px, orientation, width_px=width, occluded=occluded,
                      params=params)


def silhouette_clearance_rad(center_w_mm, X_w, Y_w, rod_diameter_mm: float):
    """Clear angle between the silhouettes of every pair of rods seen from a camera centre.

    Parameters
    ----------
    center_w_mm : array-like, shape (2,) or (3,)
        Camera centre ``(X_w, Y_w[, Z_w])``, mm (only X_w, Y_w are used: rods are vertical).
    X_w, Y_w : array-like, shape (N,) or (..., N)
        Rod axes on the map, mm (leading dimensions: independent sets of rods).
    rod_diameter_mm : float

    Returns
    -------
    clearance_rad : ndarray, shape (..., N, N)
        Angle between rod axes i and j minus both angular half-widths ``asin(r / L)``;
        negative where the silhouettes overlap (diagonal: ``-2 asin(r / L_i)``).
    distance_mm : ndarray, shape (..., N)
        Horizontal distance ``L`` of each rod axis from the camera centre.
    """
    X_w, Y_w = np.asarray(X_w, float), np.asarray(Y_w, float)
    C = np.asarray(center_w_mm, float)
    d = np.stack([X_w - C[0], Y_w - C[1]], axis=-1)
    L = np.linalg.norm(d, axis=-1)
    ang = np.arctan2(d[..., 1], d[..., 0])
    half = np.arcsin(np.clip(0.5 * rod_diameter_mm / L, 0, 1))
    sep = np.abs((ang[..., :, None] - ang[..., None, :] + np.pi) % (2 * np.pi) - np.pi)
    return sep - half[..., :, None] - half[..., None, :], L


def occluded_rods(cam: CameraParams, X_w, Y_w, rod_diameter_mm: float) -> np.ndarray:
    """Rods whose silhouette, seen from ``cam``, overlaps that of a nearer rod, shape (N,).

    ``X_w, Y_w`` may carry leading dimensions (..., N): independent sets of rods (the
    planner's translations), each judged on its own.
    """
    clear, L = silhouette_clearance_rad(cam.center_w_mm, X_w, Y_w, rod_diameter_mm)
    hit = (clear < 0) & (L[..., None, :] < L[..., :, None])
    return hit.any(axis=-1)


def group_px_for(cam: CameraParams, X_w, Y_w, rod_diameter_mm: float, pred_px=None):
    """``group_px`` of :func:`calib.detect.detect_line` for one image of rods at (X_w, Y_w).

    Two maxima belong to one rod (the two humps of a rod lit by two lasers,
    ``docs/detection.md``) when they are closer than that rod's predicted apparent
    diameter ``alpha d / Z_c``, and than 0.8 × its predicted distance to the nearest
    other rod. Both vary along the line (a far rod looks thinner), so the threshold is
    local: one value per rod at its predicted ``u``, interpolated between rods.

    ``pred_px`` (N,), px: ``project(cam, X_w, Y_w)`` where the caller has it.

    Returns
    -------
    (u_px (k,), px (k,)) or 0.0
        The rods' predicted ``u`` (sorted) and the threshold at each, px; 0.0 when no
        rod is in front of the camera (nothing grouped).
    """
    pred = project(cam, X_w, Y_w) if pred_px is None else pred_px
    _, Z_c = camera_coords(cam, X_w, Y_w)
    with np.errstate(divide="ignore", invalid="ignore"):
        diam = cam.alpha_px * rod_diameter_mm / Z_c
    keep = np.isfinite(pred) & np.isfinite(diam) & (diam > 0)
    if not keep.any():
        return 0.0
    u, diam = pred[keep], diam[keep]
    order = np.argsort(u)
    u, diam = u[order], diam[order]
    gap = np.full(u.size, np.inf)
    if u.size > 1:
        d = np.diff(u)
        gap[:-1] = d
        gap[1:] = np.minimum(gap[1:], d)
    return u, np.minimum(diam, 0.8 * gap)


def detect_rods(image, cam: CameraParams | None, X_w, Y_w, *,
                rod_diameter_mm: float = DEFAULT_ROD_DIAMETER_MM, estimator: str = "centroid",
                orientation: int = +1, saturation_level: float | None = None,
                group_px=None, params: DetectorParams = DEFAULT_DETECTOR) -> pd.DataFrame:
    """Per-rod centres of one image of rods at known map positions: THE detection path.

    ``linescan detect`` (:func:`calib.detect_dir.detect_directory`), the experiments
    (:mod:`experiments.rendered`) and the regression suite all call this, so that the
    same image gives the same ``u`` everywhere.

    Parameters
    ----------
    image : str, Path, ndarray (rows, W) or (W,), or LineImage
        DN.
    cam : CameraParams or None
        Nominal camera. With it: predicted positions (:func:`calib.model.project`),
        occlusions (:func:`occluded_rods`) and ``group_px`` (:func:`group_px_for`, unless
        given). Without it: rods by order and ``orientation`` alone.
    X_w, Y_w : array-like, shape (n_rods,)
        Map positions of rods 0 … n_rods−1, mm (NaN for an index not on the target).
    rod_diameter_mm : float
    estimator, saturation_level, params :
        See :func:`calib.detect.detect_line`.
    group_px : optional
        As :func:`calib.detect.detect_line`; default :func:`group_px_for` with ``cam``,
        else 0 (nothing grouped).
    orientation : {+1, -1}
        Rod order without ``cam`` (see :func:`match_rods`).

    Returns
    -------
    DataFrame
        As :func:`match_rods`.
    """
    X_w, Y_w = np.asarray(X_w, float), np.asarray(Y_w, float)
    pred = occ = None
    if cam is not None:
        pred = project(cam, X_w, Y_w)                    # NaN behind the camera
        occ = occluded_rods(cam, X_w, Y_w, rod_diameter_mm)
        if group_px is None:
            group_px = group_px_for(cam, X_w, Y_w, rod_diameter_mm)
    return detect_image(image, len(X_w), predicted_u_px=pred, estimator=estimator,
                        orientation=orientation, saturation_level=saturation_level,
                        occluded=occ, group_px=0.0 if group_px is None else group_px,
                        params=params)


def usable_u(rods: pd.DataFrame, keep_flagged: bool = False) -> np.ndarray:
    """``u_px`` per rod of :func:`detect_rods`, NaN where not found (or, unless
    ``keep_flagged``, saturated or ambiguous): the rods that become observations."""
    u = rods["u_px"].to_numpy(float).copy()
    bad = ~rods["found"].to_numpy(bool)
    if not keep_flagged:
        bad |= rods["saturated"].to_numpy(bool) | rods["ambiguous"].to_numpy(bool)
    u[bad] = np.nan
    return u
