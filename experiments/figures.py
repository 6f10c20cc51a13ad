"""Figures of the reports (PNG, matplotlib, Agg): error maps, line profiles, sweep curves.

SYNOPSIS::

    figures.error_map(models, true_cameras, points_df, "reports/error_map.png")
    figures.line_profiles(profiles, "reports/line_profiles.png")

Units and frames: ``docs/conventions.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure  # OO API: no pyplot, no global backend switch
from matplotlib.patches import Ellipse

from calib.fileio import save_figure
from calib.model import project

from . import protocol, trial


def model_error_grid(model, true_cameras, nx: int = 41, ny: int = 33):
    """Error of ``model`` over the field on noise-free pixel pairs (calibration error only).

    Returns
    -------
    X, Y : ndarray, shape (ny, nx)
        Grid over :data:`experiments.protocol.FIELD_MM`, mm.
    err : ndarray, shape (ny, nx)
        ``|measured − true|``, mm; NaN where the pair cannot be measured.
    """
    (x0, x1), (y0, y1) = protocol.FIELD_MM
    X, Y = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
    u1 = project(true_cameras[0], X.ravel(), Y.ravel())
    u2 = project(true_cameras[1], X.ravel(), Y.ravel())
    Xm, Ym = model.measure(u1, u2, on_invalid="nan")
    err = np.hypot(Xm - X.ravel(), Ym - Y.ravel()).reshape(X.shape)
    return X, Y, err


def error_map(models: dict, true_cameras, points, path, title: str = "",
              arrow_scale_mm: float = 50.0):
    """One panel per method: calibration error over the field, test-point errors, 1σ.

    Parameters
    ----------
    models : dict
        Arm ``(method, corrected)`` (or a method name: uncorrected) → ``StereoModel``;
        one panel per arm, in :func:`experiments.trial.arms` order (2 × 2 for four).
    true_cameras : (CameraParams, CameraParams)
    points : pandas.DataFrame
        Table 2 long format (every arm, with ``corrected``) of the same trial.
    path : path-like
        Output PNG.
    arrow_scale_mm : float
        Drawing scale: 1 mm of error is drawn as ``arrow_scale_mm`` mm in the
        field (so are the ellipses).

    Notes
    -----
    The colour map is ``|Δ|`` of noise-free pairs through the calibrated model
    (the calibration error alone). Arrows are the measured errors of the test
    points (calibration error plus the noise of the test pair); ellipses are
    their predicted 1σ (from ``StereoModel.point_covariance``).
    """
    from .tables import arm_labels

    models = {k if isinstance(k, tuple) else (k, False): v for k, v in models.items()}
    methods = [a for a in trial.arms() if a in models]
    ncol = 2 if len(methods) > 2 else len(methods)
    nrow = -(-len(methods) // ncol)
    fig = Figure(figsize=(6.2 * ncol, 5.0 * nrow))
    axes = fig.subplots(nrow, ncol, squeeze=False)
    grids = {m: model_error_grid(models[m], true_cameras) for m in methods}
    vmax = max(float(np.nanmax(g[2])) for g in grids.values()) or 1.0
    labels = arm_labels(points)
    for ax, arm in zip(axes.ravel(), methods):
        X, Y, err = grids[arm]
        m = trial.arm_label(*arm)
        im = ax.pcolormesh(X, Y, err, shading="auto", cmap="viridis", vmin=0, vmax=vmax)
        p = points[labels == m]
        ax.quiver(p["X_true"], p["Y_true"], p["dX"] * arrow_scale_mm, p["dY"] * arrow_scale_mm,
                  angles="xy", scale_units="xy", scale=1, color="w", width=0.004)
        for _, r in p.iterrows():
            C = np.array([[r["sigma_X"] ** 2, r.get("cov_XY", 0.0)],
                          [r.get("cov_XY", 0.0), r["sigma_Y"] ** 2]])
            if np.all(np.isfinite(C)):
                w, V = np.linalg.eigh(C)
                ang = np.degrees(np.arctan2(V[1, 1], V[0, 1]))
                ax.add_patch(Ellipse((r["X_true"], r["Y_true"]),
                                     2 * np.sqrt(w[1]) * arrow_scale_mm,
                                     2 * np.sqrt(max(w[0], 0.0)) * arrow_scale_mm, angle=ang,
                                     fill=False, ec="tab:red", lw=1.0))
        ax.plot(p["X_true"], p["Y_true"], "k.", ms=3)
        rx = np.sqrt(np.nanmean(p["dX"] ** 2))
        ry = np.sqrt(np.nanmean(p["dY"] ** 2))
        ax.set_title(f"{m}: RMS ΔX {rx:.3f} mm, ΔY {ry:.3f} mm")
        ax.set_xlabel("X_w (mm)")
        ax.set_ylabel("Y_w (mm)")
        ax.set_aspect("equal")
        fig.colorbar(im, ax=ax, shrink=0.8, label="|Δ| noise-free pairs (mm)")
    fig.suptitle(f"{title}\narrows: test-point errors ×{arrow_scale_mm:g}; "
                 f"red: predicted 1σ ×{arrow_scale_mm:g}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return Path(path)


def line_profiles(profiles: list, path, title: str = ""):
    """One line profile per camera with the detected and true centres.

    Parameters
    ----------
    profiles : list of dict
        Each ``{"camera": k, "translation": t, "profile": (W,) row-mean DN,
        "u_detected": (R,), "u_true": (R,)}``.
    path : path-like
    """
    fig = Figure(figsize=(11, 2.6 * len(profiles)))
    axes = fig.subplots(len(profiles), 1, squeeze=False)
    for ax, p in zip(axes[:, 0], profiles):
        prof = np.asarray(p["profile"], float)
        ax.plot(np.arange(len(prof)), prof, lw=0.7, color="k")
        for u in np.asarray(p.get("u_true", []), float):
            ax.axvline(u, color="tab:green", lw=0.8, ls=":")
        ud = np.asarray(p["u_detected"], float)
        ud = ud[np.isfinite(ud)]
        ax.plot(ud, np.interp(ud, np.arange(len(prof)), prof), "rv", ms=6,
                label="detected centre")
        if ud.size:      # zoom on the rods: most of the line is background
            ax.set_xlim(max(ud.min() - 40, 0), min(ud.max() + 40, len(prof)))
        ax.set_title(f"camera {p['camera']}, translation {p['translation']} "
                     f"(dotted: true rod-axis projection)", fontsize=9)
        ax.set_xlabel("u (px)")
        ax.set_ylabel("row mean (DN)")
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return Path(path)
