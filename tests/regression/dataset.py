"""The regression data set: where it lives and how it is scored (detect → calibrate → measure).

Layout of ``tests/regression/data/``::

    calib_wang2022/   camK_tNN.png, targets.csv, truth.csv, rig.json, manifest.json
                      (``linescan render`` of the 8-rod target, n = 7)
    calib_ma2014/     the same for one rod at each of ma2014's 15 special locations
    test_points/      camK_pNN.png, points.csv, truth.csv (one rod at each Table 2 point)
    metadata.json     render settings and the spread of the scores over render seeds
    expected.json     the exact output of :func:`score` on the committed images

:func:`score` is deterministic (no renderer, no random numbers): the committed images
through the per-image detection of ``linescan detect``
(:func:`calib.rod_matching.detect_rods`), both calibrations and the measurement of the
test points. ``expected.json`` pins its output to ~1e-9 relative; ``metadata.json``'s
spread over seeds is only for the separate statistical test.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

DATA = Path(__file__).resolve().parent / "data"
EXPECTED = DATA / "expected.json"

#: Scored quantities (per method).
METRICS = ("rms_px_cam1", "rms_px_cam2", "rms_x_mm", "rms_y_mm", "max_abs_dx_mm",
           "max_abs_dy_mm", "err_cam1_alpha_px", "err_cam1_u0_px", "err_cam2_alpha_px",
           "err_cam2_u0_px")


def rod_diameter_mm(d: Path) -> float:
    """The rendered rod diameter from a folder's ``manifest.json`` (mm)."""
    return float(json.loads((d / "manifest.json").read_text())["rig"]["target"]["rod_diameter_mm"])


def detect_test_points(d: Path, cameras: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Test points (M, 2) mm and their detected u in cameras 1 and 2 (M,), px (NaN: none)."""
    from calib.detect_dir import manifest_saturation
    from calib.rod_matching import detect_rods, usable_u

    pts = pd.read_csv(d / "points.csv").sort_values("point")
    P = pts[["X_w", "Y_w"]].to_numpy(float)
    diam, level = rod_diameter_mm(d), manifest_saturation(d)
    u = {}
    for k in (1, 2):
        u[k] = np.array([usable_u(detect_rods(d / f"cam{k}_p{int(p):02d}.png", cameras[k],
                                              P[i:i + 1, 0], P[i:i + 1, 1],
                                              rod_diameter_mm=diam, saturation_level=level))[0]
                         for i, p in enumerate(pts["point"])])
    return P, u[1], u[2]


def score(data_dir=DATA) -> dict:
    """Detect, calibrate both methods and measure the test points of a data set.

    Returns
    -------
    dict
        ``{"detection": {"rms_px", "n_obs"}, "u_px": {"wang2022": [...], "ma2014": [...],
        "test_cam1": [...], "test_cam2": [...]}, "wang2022": {metric: value, "sigma_px": [...],
        "sd": {...}}, "ma2014": {...}}`` with :data:`METRICS` per method (mm, px), every
        detected u (NaN written as None), so that a change anywhere shows, and ``sd``:
        the fit's standard errors of α and u0 per camera (its covariance) and the RMS
        predicted σ of the measured points (``x_mm, y_mm``).
    """
    from calib.detect_dir import detect_directory, read_rig_cameras
    from calib.stereo import calibrate
    from experiments import metrics

    d = Path(data_dir)
    cams = read_rig_cameras(d / "calib_wang2022" / "rig.json")
    true = (cams[1], cams[2])
    P, u1, u2 = detect_test_points(d / "test_points", cams)
    out = {"u_px": {"test_cam1": _listed(u1), "test_cam2": _listed(u2)}}
    for method in ("wang2022", "ma2014"):
        cdir = d / f"calib_{method}"
        obs, _ = detect_directory(cdir, rod_diameter_mm=rod_diameter_mm(cdir))
        out["u_px"][method] = _listed(obs["u"].to_numpy(float))
        if method == "wang2022":
            truth = pd.read_csv(cdir / "truth.csv")
            m = obs.merge(truth, on=["camera", "translation", "rod"])
            out["detection"] = {"rms_px": float(np.sqrt(np.mean((m["u"] - m["u_true"]) ** 2))),
                                "n_obs": int(len(obs))}
        model = calibrate(obs, method=method)
        pts = metrics.measure_points(model, u1, u2, P, tuple(model.sigma_px))
        row = metrics.summarise(model, pts, true)
        out[method] = {k: float(row[k]) for k in METRICS}
        out[method]["sigma_px"] = [float(s) for s in model.sigma_px]
        # the fit's own standard errors: the scale of the exact test's fit tolerance
        names = model.covariance_names
        sd = {f"cam{k + 1}_{p}": float(np.sqrt(C[names.index(p), names.index(p)]))
              for k, C in enumerate(model.covariance) for p in ("alpha_px", "u0_px")}
        sd.update(x_mm=float(row["pred_sigma_x_mm"]), y_mm=float(row["pred_sigma_y_mm"]))
        out[method]["sd"] = sd
    return out


def _listed(a) -> list:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(a, float)]
