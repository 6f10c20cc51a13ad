"""The regression data set: where it lives and how it is scored (detect → calibrate → measure).

Layout of ``tests/regression/data/``::

    calib_wang2022/   camK_tNN.png, targets.csv, truth.csv, rig.json, manifest.json
                      (``linescan render`` of the 8-rod target, n = 7)
    calib_ma2014/     the same for one rod at each of ma2014's 15 special locations
    test_points/      camK_pNN.png, points.csv, truth.csv (one rod at each Table 2 point)
    metadata.json     settings, recorded values, trial-to-trial spread, tolerances

:func:`score` is what the test and ``regenerate`` both run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

DATA = Path(__file__).resolve().parent / "data"

#: Scored quantities (per method) held to the recorded values.
METRICS = ("rms_px_cam1", "rms_px_cam2", "rms_x_mm", "rms_y_mm", "max_abs_dx_mm",
           "max_abs_dy_mm", "err_cam1_alpha_px", "err_cam1_u0_px", "err_cam2_alpha_px",
           "err_cam2_u0_px")


def _test_pixels(d: Path, cameras: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from calib.model import project
    from calib.rod_matching import detect_image

    pts = pd.read_csv(d / "points.csv").sort_values("point")
    P = pts[["X_w", "Y_w"]].to_numpy(float)
    u = {}
    for k in (1, 2):
        pred = project(cameras[k], P[:, 0], P[:, 1])
        vals = []
        for i, p in enumerate(pts["point"]):
            res = detect_image(d / f"cam{k}_p{int(p):02d}.png", 1, predicted_u=pred[i:i + 1])
            r = res.iloc[0]
            vals.append(r["u_px"] if r["found"] and not (r["saturated"] or r["ambiguous"])
                        else np.nan)
        u[k] = np.asarray(vals, float)
    return P, u[1], u[2]


def score(data_dir=DATA) -> dict:
    """Detect, calibrate both methods and measure the test points of a data set.

    Returns
    -------
    dict
        ``{"detection": {"rms_px": ..., "n_obs": ...}, "wang2022": {metric: value}, "ma2014":
        {...}}`` with :data:`METRICS` per method (mm, px).
    """
    from calib.detect_dir import detect_directory, read_rig_cameras
    from calib.stereo import calibrate
    from experiments import metrics

    d = Path(data_dir)
    cams = read_rig_cameras(d / "calib_wang2022" / "rig.json")
    true = (cams[1], cams[2])
    P, u1, u2 = _test_pixels(d / "test_points", cams)
    out = {}
    for method in ("wang2022", "ma2014"):
        obs, _ = detect_directory(d / f"calib_{method}")
        if method == "wang2022":
            truth = pd.read_csv(d / "calib_wang2022" / "truth.csv")
            m = obs.merge(truth, on=["camera", "translation", "rod"])
            out["detection"] = {"rms_px": float(np.sqrt(np.mean((m["u"] - m["u_true"]) ** 2))),
                                "n_obs": int(len(obs))}
        model = calibrate(obs, method=method)
        pts = metrics.measure_points(model, u1, u2, P, tuple(model.sigma_px))
        row = metrics.summarise(model, pts, true)
        out[method] = {k: float(row[k]) for k in METRICS}
    return out
