"""One trial: calibrate both methods on one data set and score them on Table 2's points.

SYNOPSIS::

    data = trial.analytic_data(cameras, sigma_px=0.43, seed=1, point=0, trial=0)
    rows, points, models = trial.evaluate(data, cameras)

A trial's data (:class:`TrialData`) comes either from exact projection plus
Gaussian noise (:func:`analytic_data`) or from rendered, detected line images
(``experiments.rendered.rendered_data``); :func:`evaluate` treats both alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from calib.errors import LinescanError
from calib.model import project

from . import metrics, protocol, seeds


@dataclass(frozen=True)
class TrialData:
    """Everything one trial needs to calibrate and measure.

    Attributes
    ----------
    data : {"analytic", "rendered"}
    obs : dict
        Method name → calibration observations table (``docs/conventions.md``),
        each under that method's own protocol.
    u_test_px : (ndarray, ndarray)
        Observed pixel pair of each test point, shape (M,) each, px; NaN where
        a rod was not detected.
    points_mm : ndarray, shape (M, 2)
        True test points, mm.
    sigma_px : float or None
        Known pixel noise σ (analytic data), or None: then the covariance and
        the predicted σ use each model's own residual estimate.
    detection_rms_px : float
        RMS of (observed − true) u over the calibration observations of
        ``wang2022`` — the equivalent detection σ of this trial's data.
    extra : dict
        Data-specific scalars carried into the results rows.
    aux : dict
        Anything else for the reports (line profiles, say); not in the rows.
    """

    data: str
    obs: dict
    u_test_px: tuple
    points_mm: np.ndarray
    sigma_px: float | None
    detection_rms_px: float
    extra: dict = field(default_factory=dict)
    aux: dict = field(default_factory=dict)


def analytic_data(cameras, sigma_px: float, seed: int, point: int, trial: int,
                  n_translations: int = protocol.N_TRANSLATIONS,
                  points_mm=protocol.TEST_POINTS_MM) -> TrialData:
    """Analytic trial data: exact projection (Eq. 2, 7, 8) plus i.i.d. N(0, σ²) px.

    The two methods see independent calibration noise (different rods) but the
    same noisy test pairs, as they would measure the same test images.
    """
    obs = {m: protocol.analytic_calibration(cameras, m, sigma_px,
                                            seeds.rng(seed, point, trial, f"calib_{m}"),
                                            n_translations=n_translations)
           for m in protocol.METHODS}
    u1, u2 = protocol.analytic_test_pixels(cameras, points_mm, sigma_px,
                                           seeds.rng(seed, point, trial, "test"))
    det = detection_rms(cameras, obs["wang2022"])
    return TrialData("analytic", obs, (u1, u2), np.asarray(points_mm, float), float(sigma_px),
                     det)


def detection_rms(cameras, obs: pd.DataFrame, u_true=None) -> float:
    """RMS of observed − true u over an observations table, px (the equivalent σ)."""
    if u_true is None:
        u_true = np.empty(len(obs))
        for cam in cameras:
            m = (obs["camera"] == cam.id).to_numpy()
            u_true[m] = project(cam, obs["X_w"].to_numpy()[m], obs["Y_w"].to_numpy()[m])
    r = obs["u"].to_numpy(float) - np.asarray(u_true, float)
    r = r[np.isfinite(r)]
    return float(np.sqrt(np.mean(r ** 2))) if r.size else float("nan")


def evaluate(data: TrialData, true_cameras):
    """Calibrate each method on its own observations and score it on the test points.

    Parameters
    ----------
    data : TrialData
    true_cameras : (CameraParams, CameraParams)

    Returns
    -------
    rows : list of dict
        One per method: ``method``, ``data``, ``status`` ("ok", or the error
        class when calibration or measuring failed — its metrics are then NaN
        and ``detail`` holds the message),
        the fields of :func:`experiments.metrics.summarise`,
        ``detection_rms_px``, ``sigma_px`` and ``data.extra``.
    points : pandas.DataFrame
        Table 2's long format (:data:`experiments.metrics.TABLE2_COLUMNS`) for
        both methods.
    models : dict
        Method → ``StereoModel`` (absent where calibration failed).
    """
    from calib.stereo import calibrate

    rows, pts, models = [], [], {}
    for method in protocol.METHODS:
        base = {"method": method, "data": data.data, "detection_rms_px": data.detection_rms_px,
                "sigma_px": np.nan if data.sigma_px is None else data.sigma_px, **data.extra}
        try:
            model = calibrate(data.obs[method], method=method, sigma_px=data.sigma_px)
            sigma = data.sigma_px if data.sigma_px is not None else tuple(model.sigma_px)
            p = metrics.measure_points(model, *data.u_test_px, data.points_mm, sigma)
        except LinescanError as exc:
            rows.append({**base, "status": type(exc).__name__, "detail": str(exc)})
            continue
        models[method] = model
        pts.append(p)
        rows.append({**base, "status": "ok", **metrics.summarise(model, p, true_cameras)})
    points = pd.concat(pts, ignore_index=True) if pts else pd.DataFrame(
        columns=list(metrics.TABLE2_COLUMNS))
    return rows, points, models
