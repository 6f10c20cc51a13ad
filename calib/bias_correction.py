"""Removing the detection bias of thick rods inside calibration and measurement (Heikkilä 2000).

SYNOPSIS::

    import calib
    from calib.bias_correction import measure_corrected
    from calib.lasers import read_illumination
    ill = read_illumination("scenes/default.toml")      # lasers, rod diameter, PSF
    model = calib.calibrate(obs_df, method="wang2022", correct_bias=True, rig=ill)
    model.fit_info["bias_correction"]["iterations"]      # re-calibrations done
    X_w, Y_w = measure_corrected(model, u1_px, u2_px)    # uses the model's own block

The detector reports the centre of a rod's lit, visible surface, not its axis
(:mod:`calib.rod_bias`). The loop of Heikkilä (2000) for circular control points:

1. calibrate from the observed ``u``;
2. predict every observation's bias ``b`` from the current cameras (all rods of its
   image: ``translation`` groups, or ``targets``);
3. calibrate again from ``u - b``, without the rods the model finds no spot for or
   flags at the current cameras (its noise-free detection would drop them, so ``b`` is
   not their spot's; the detector kept them only because noise moved its thresholds:
   glossy rods, ``docs/findings.md`` §9; judged at each pass, so that a flag raised only
   at the uncorrected cameras does not cost the rod for good, and a rod that comes back
   and is flagged again stays out, so that a flag near its threshold cannot make the
   loop oscillate);
   repeat 2-3 until ``b`` changes by less than ``tol_px`` (0.001 px) anywhere and the
   rods left out are those of the last fit, at most ``max_iterations`` times. While no
   row has been left out, the last check is skipped when the loop's contraction
   predicts it with a margin (``KAPPA``): after the refit from ``b_k``, with
   ``theta = c_k / c_(k-1)`` the ratio of the last two changes,
   ``theta / (1 - theta) * c_k < KAPPA * tol_px`` (the remaining change of a contraction
   of rate ``theta``); ``fit_info`` then says ``last_change_predicted``. Both stops return
   the same model, the fit from ``b_k``; only the bias pass that would confirm it is saved.
   (Once a row has been left out, every stop is measured: the confirming pass could leave
   out another.)

Measurement does the same per pair: triangulate, predict the bias of a single rod at
the point in each camera, triangulate ``u - b`` again, until the point moves by less
than ``tol_px`` in either image. Why it converges from the flat valley of Eq. 14:
``docs/method.md``, "Correcting the detection bias". Units: ``docs/conventions.md``.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd

from .detector_params import DEFAULT_DETECTOR
from .errors import InputError, ModelFileError
from .frozen import thaw
from .image_plan import image_plan
from .lasers import Illumination
from .methods import lens_model
from .model import CameraParams, camera_coords
from .placement import placed_plan
from .rod_bias import predict_images

#: Pairs above which :func:`measure_corrected` reads the lone-rod bias from a table.
TABLE_ABOVE = 256

#: Stop when no predicted bias changes by more than this between iterations, px.
TOL_PX = 1e-3
#: Re-calibrations at most.
MAX_ITERATIONS = 10
#: The predicted stop (module docstring): the loop contracts by ``theta`` = this change
#: over the last; when ``theta <= THETA_MAX`` and ``theta / (1 - theta)`` times the
#: change is below ``KAPPA * tol_px``, the next change is below ``tol_px`` with a
#: margin of ``1 / KAPPA`` and is not computed (Hairer & Wanner 1996, "Solving Ordinary
#: Differential Equations II", §IV.8, the stopping rule of the simplified Newton
#: iteration, kappa = 1e-1 ... 1e-2; we take its larger end: our choice).
KAPPA = 0.1
THETA_MAX = 0.5
#: The detector's parameters for the flags of :func:`observation_bias` (``ambiguous``):
#: the default ones, except that "wide" (a FWHM above 1.6 x the image's median, the
#: detector's guess, without knowing whose light is whose, that two rods' spots merged)
#: never flags: the model tells merged rods apart directly (a rod with no spot, a
#: neighbour's predicted centre in the window, a spot off the silhouette), and the flag
#: moves no centre. On a glossy rod the FWHM at the top glint spans one glint or both, so
#: the image's median, and with it the flag, flips with the cameras' last 0.1 px
#: (``docs/findings.md`` §9; our choice).
VOUCH_DETECTOR = DEFAULT_DETECTOR.replace(max_width_ratio=1e9)


def bias_camera(model, camera_id: int) -> CameraParams:
    """The camera of ``model`` as :class:`CameraParams` with its lens as Eq. 7.

    A lens model that rebuilds its polynomial from k (Eq. 7: wang2022, truth; the
    registry's ``lens.stores_coeffs`` is False) is Eq. 7 already; a stored polynomial such as
    ma2014's cubic ``(0, 1, c2, c3, 0, 0)`` is ``k0 = c2, k1 = c3`` (one with ``c0 != 0``,
    ``c1 != 1`` or ``c4 != 0`` cannot be written so and raises
    :class:`~calib.errors.InputError`).
    """
    cam = model.cameras[camera_id - 1]
    c = np.asarray(model.lens_coeffs[camera_id - 1], float)
    if not lens_model(model.method).stores_coeffs:
        return cam
    if c[0] != 0.0 or c[1] != 1.0 or c[4] != 0.0:
        raise InputError(f"camera {camera_id}: lens polynomial {c.tolist()} is not of the "
                         "form of Eq. 7; the bias model cannot use it")
    return cam.replace(k0=float(c[2]), k1=float(c[3]), k2=float(c[5]))


def observation_bias(cameras, obs: pd.DataFrame, ill: Illumination,
                     targets: pd.DataFrame | None = None, plan: list | None = None,
                     ambiguous: bool = False):
    """Predicted detection bias of every row of an observations table, px, shape (N,).

    Parameters
    ----------
    cameras : {camera id: CameraParams}
        The current estimate (lens as Eq. 7, :func:`bias_camera`).
    obs : DataFrame
        ``camera, X_w, Y_w, u`` and optionally ``translation, rod``
        (``docs/conventions.md``). Rows of one translation are one image per camera:
        its rods shade and hide each other. Without ``translation`` every row is a rod
        standing alone.
    ill : Illumination
    targets : DataFrame, optional
        ``translation, rod, X_w, Y_w`` of *every* rod that stood in each placement
        (``targets.csv``), so that rods the detector dropped still shade the others;
        default: the rods present in ``obs`` for that translation (either camera).
    plan : list, optional
        :func:`image_plan` of ``obs`` and ``targets``, if already computed.
    ambiguous : bool
        Also return which rows the model cannot vouch for (below; its detector's
        parameters are then :data:`VOUCH_DETECTOR`, which moves no centre).

    Returns
    -------
    ndarray (N,)
        NaN where the model finds no spot for an observed rod (no correction is applied
        there; :func:`calibrate_corrected` counts them as ``n_unpredicted``).
    ndarray of bool (N,)
        Only with ``ambiguous``: rows whose spot the model's own noise-free detection
        flags (merged with or too close to a neighbour's, :func:`calib.rod_bias.
        predict_image`'s ``ambiguous``), or places further from the axis than the rod's
        apparent radius ``alpha d / (2 Z_c)`` (a spot on the rod cannot lie off its
        silhouette: the model's spot is a neighbour's): a spot the detector would have
        dropped noise-free, whose predicted bias is not that of what was detected.
    """
    b = np.zeros(len(obs))
    amb = np.zeros(len(obs), bool)
    plan = image_plan(obs, targets) if plan is None else plan
    for cid in sorted({entry[0] for entry in plan}):   # all images of a camera in one call
        mine = [entry for entry in plan if entry[0] == cid]
        sizes = [len(entry[2]) for entry in mine]
        X_all = np.concatenate([entry[2] for entry in mine])
        Y_all = np.concatenate([entry[3] for entry in mine])
        res = predict_images(cameras[cid], X_all, Y_all, np.repeat(np.arange(len(mine)), sizes),
                             ill, params=VOUCH_DETECTOR if ambiguous else DEFAULT_DETECTOR)
        # each row's rod among all the camera's rods, and the rows, in plan order
        at = np.concatenate([off + entry[4] for entry, off in
                             zip(mine, np.cumsum([0] + sizes[:-1]))])
        rows = np.concatenate([entry[1] for entry in mine])
        bias = res.bias_px[at]
        b[rows] = bias
        if ambiguous:                      # only the loop asks (the off-rod test below)
            _, Z_c = camera_coords(cameras[cid], X_all[at], Y_all[at])
            far = np.abs(bias) > 0.5 * cameras[cid].alpha_px * ill.rod_diameter_mm / Z_c
            amb[rows] = res.ambiguous[at] | far
    return (b, amb) if ambiguous else b


def calibrate_corrected(observations: pd.DataFrame, ill: Illumination, fit,
                        *, targets: pd.DataFrame | None = None, tol_px: float = TOL_PX,
                        max_iterations: int = MAX_ITERATIONS, initial=None):
    """Calibrate with the detection bias removed (the loop of the module docstring).

    Parameters
    ----------
    observations : DataFrame
        As :func:`calib.stereo.calibrate`.
    ill : Illumination
        Lasers, rod diameter, PSF and estimator of the detection.
    fit : callable
        ``fit(observations) -> StereoModel``: the uncorrected calibration, for example
        ``functools.partial(calib.stereo.calibrate, method="ma2014")``. Users call
        ``calib.calibrate(..., correct_bias=True, rig=...)``, which passes it.
    targets : DataFrame, optional
        Every rod of every placement (see :func:`observation_bias`).
    tol_px, max_iterations :
        Stop when the bias changes by less than ``tol_px`` everywhere; at most
        ``max_iterations`` re-calibrations.
    initial : StereoModel, optional
        The uncorrected fit, if already computed.

    Returns
    -------
    StereoModel
        Calibrated from ``u - b``; ``fit_info["bias_correction"]`` holds ``illumination``
        (:meth:`Illumination.to_dict`: what the correction used), ``iterations``,
        ``converged``, ``last_change_px`` (measured, or with ``last_change_predicted`` the
        predicted bound of the skipped check: module docstring), ``tol_px``,
        ``bias_rms_px`` / ``bias_max_px`` (of the final correction), ``n_unpredicted``,
        ``n_left_out`` (rows left out of the last fit: the model found no spot for them,
        or flagged it) and the ``history_px`` of measured changes.
    """
    if not isinstance(ill, Illumination):
        raise InputError("correct_bias needs the lasers: pass rig=Illumination "
                         "(calib.lasers.read_illumination(RIG))")
    if int(max_iterations) < 1:
        raise InputError(f"max_iterations must be >= 1, got {max_iterations}")
    model = initial if initial is not None else fit(observations)
    u = observations["u"].to_numpy(float)
    b_prev = np.zeros(len(u))
    plan = image_plan(observations, targets)
    history = []
    out = np.zeros(len(u), bool)             # rows left out of the fit (see the loop)
    out_fit, back, stuck = out.copy(), out.copy(), out.copy()
    converged = predicted = False
    n_iter, next_change = 0, None
    for n_iter in range(1, int(max_iterations) + 1):
        cams = {k: bias_camera(model, k) for k in (1, 2)}
        block = model.fit_info.get("placement")       # wang2022p: the rods as placed
        b_raw, amb = observation_bias(cams, observations, ill, ambiguous=True,
                                      plan=plan if block is None else
                                      placed_plan(plan, observations["translation"], block))
        b = np.nan_to_num(b_raw, nan=0.0)
        n_unpredicted = int(np.isnan(b_raw).sum())
        # a rod the model finds no spot for, or flags (see observation_bias), at the
        # current cameras is one the detector drops noise-free: its bias is unknown, and it
        # is left out of this fit; one that came back and is flagged again stays out (a
        # flag that flips near its threshold would make the loop oscillate; findings §9)
        flag = amb | np.isnan(b_raw)
        back |= out & ~flag
        stuck |= back & flag
        out = flag | stuck
        change = float(np.max(np.abs(b - b_prev)[~out])) if (~out).any() else 0.0
        history.append(change)
        if n_iter > 1 and change < tol_px and (out == out_fit).all():
            converged = True
            n_iter -= 1            # this bias is the one the current model was fitted to
            break
        corrected = observations.assign(u=u - b)
        model = fit(corrected[~out].reset_index(drop=True) if out.any() else corrected)
        b_prev, out_fit = b, out.copy()
        next_change = None if (out | back).any() else _predicted_change(history)
        if next_change is not None and next_change < KAPPA * tol_px:
            converged = predicted = True       # the next check would pass: not computed
            break
    info = dict(model.fit_info)
    info["bias_correction"] = {
        "illumination": ill.to_dict(), "iterations": n_iter, "converged": converged,
        "last_change_px": next_change if predicted else history[-1],
        "last_change_predicted": predicted, "tol_px": float(tol_px),
        "history_px": [float(h) for h in history],
        "bias_rms_px": float(math.sqrt(np.mean(b_prev**2))) if len(b_prev) else 0.0,
        "bias_max_px": float(np.max(np.abs(b_prev))) if len(b_prev) else 0.0,
        "n_unpredicted": n_unpredicted, "n_left_out": int(out_fit.sum()),
    }
    return replace(model, fit_info=info)


def _predicted_change(history):
    # theta / (1 - theta) * c_k, the remaining change of a contraction of rate theta (the
    # ratio of the last two changes); None before two changes or unless theta <= THETA_MAX
    if len(history) < 2 or not history[-2] > 0:
        return None
    theta = history[-1] / history[-2]
    return theta / (1.0 - theta) * history[-1] if theta <= THETA_MAX else None


def measure_corrected(model, u1_px, u2_px, ill: Illumination | None = None, *,
                      tol_px: float = TOL_PX, max_iterations: int = MAX_ITERATIONS,
                      on_invalid: str = "raise", table_above: int = TABLE_ABOVE,
                      return_unpredicted: bool = False):
    """Triangulate pixel pairs of single rods with their detection bias removed.

    Parameters
    ----------
    model : StereoModel
    u1_px, u2_px : array-like, shape (N,)
        Detected centres in cameras 1 and 2, px.
    ill : Illumination, optional
        Default: the one stored in ``model.fit_info["bias_correction"]``.
    tol_px, max_iterations :
        Stop when the predicted biases change by less than ``tol_px``.
    table_above : int
        Above this many pairs the lone-rod bias is read from a
        :class:`calib.layout_bias.LoneTable` over the measured points (bilinear, within
        ~0.002 px of the model, ``docs/method.md``); at or below it, the model itself
        (each iteration one :func:`calib.layout_bias.alone_bias` call per camera, every
        pair a lone rod of its own image: the same bits as a call per pair).
    return_unpredicted : bool
        Also return which pairs had a bias the model could not predict.

    Returns
    -------
    X_w, Y_w : ndarray (N,), mm
    iterations : int
        Triangulations after the first.
    unpredicted : ndarray of bool (N,)
        Only with ``return_unpredicted``: pairs measured where the model finds no spot
        for the rod in camera 1 or 2 (on the table path: where a node next to the point
        has none), so that camera's bias was left uncorrected (0) in the last
        iteration. Invalid pairs (NaN) are not counted.
    """

    if ill is None:
        ill = illumination_from_model(model)
        if ill is None:
            raise InputError("the model holds no bias-correction block (lasers); calibrate "
                             "with --correct-bias --rig RIG, or pass the lasers")
    u1 = np.atleast_1d(np.asarray(u1_px, float))
    u2 = np.atleast_1d(np.asarray(u2_px, float))
    cams = (bias_camera(model, 1), bias_camera(model, 2))
    X, Y = model.measure(u1, u2, on_invalid=on_invalid)
    b = np.zeros((2, len(u1)))
    n_iter = 0
    ok = np.isfinite(X) & np.isfinite(Y)
    table = _lone_table(cams, ill, X[ok], Y[ok]) if ok.sum() > int(table_above) else None
    unpredicted = np.zeros(len(u1), bool)
    while n_iter < int(max_iterations):
        n_iter += 1
        new = np.zeros_like(b)
        unpredicted[:] = False
        ok = np.isfinite(X) & np.isfinite(Y)
        if table is not None:
            new[:, ok] = table(X[ok], Y[ok])
            unpredicted[ok] = table.unpredicted_at(X[ok], Y[ok]).any(axis=0)
        else:              # each pair a lone rod, an image of its own: one call per camera
            from .layout_bias import alone_bias
            at = np.flatnonzero(ok)
            for k, cam in enumerate(cams):
                v = alone_bias(cam, X[at], Y[at], ill)
                new[k, at] = np.where(np.isfinite(v), v, 0.0)
                unpredicted[at] |= ~np.isfinite(v)
        change = float(np.max(np.abs(new - b))) if b.size else 0.0
        b = new
        X, Y = model.measure(u1 - b[0], u2 - b[1], on_invalid=on_invalid)
        if change < tol_px:
            break
    unpredicted &= np.isfinite(X) & np.isfinite(Y)
    return (X, Y, n_iter, unpredicted) if return_unpredicted else (X, Y, n_iter)


def _lone_table(cams, ill, X, Y):
    from .layout_bias import LONE_STEP_MM, LoneTable

    pad = LONE_STEP_MM[0]        # the corrected points move by well under a node
    lo, hi = np.array([X.min(), Y.min()]) - pad, np.array([X.max(), Y.max()]) + pad
    step = np.maximum(LONE_STEP_MM, (hi - lo) / 100.0)          # at most ~101 x 101 nodes
    return LoneTable(cams, ill, (lo[0], hi[0]), (lo[1], hi[1]), step_mm=tuple(step))


def illumination_from_model(model):
    """The lasers, rod diameter, PSF and estimator a bias-corrected calibration used
    (``fit_info["bias_correction"]["illumination"]``, written by
    :func:`calib.bias_correction.calibrate_corrected`), as a
    :class:`calib.lasers.Illumination`; None when the model was not bias-corrected."""
    block = thaw(model.fit_info).get("bias_correction")
    if not isinstance(block, dict) or "illumination" not in block:
        return None
    try:
        return Illumination.from_dict(block["illumination"])
    except InputError as exc:
        raise ModelFileError(f"bias_correction block: {exc}") from None
