"""Synthetic worlds with known truth: the paper's rig, target placements, observations.

SYNOPSIS::

    from calib import synthetic
    cams = synthetic.table1_rig()                        # Table 1 of the paper
    pts = synthetic.target_points(n_translations=7)      # 56 rod positions, zigzag
    obs = synthetic.observe(cams, pts, sigma_px=0.43, rng=np.random.default_rng(1))
    synthetic.TABLE2_POINTS                              # the 21 test points of Table 2
    synthetic.TABLE2_PAPER                               # the paper's Table 2 numbers

Units, frames and the observations table: ``docs/conventions.md``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .errors import InputError
from .model import DEFAULT_WIDTH_PX, TABLE1, CameraParams, project

#: Default measurement field ``((X_min, X_max), (Y_min, Y_max))``, mm (Table 2's field).
FIELD_MM = ((-500.0, 500.0), (-400.0, 400.0))


def table1_rig() -> tuple[CameraParams, CameraParams]:
    """The two cameras of Table 1 (Wang et al. 2022), the project's default rig."""
    return TABLE1


def random_rig(rng, field_mm=FIELD_MM, width_px: int = DEFAULT_WIDTH_PX, distortion: bool = True):
    """A random plausible rig: camera 1 left of the field, camera 2 right, both aimed at it.

    Each camera's projection centre is 1000–1600 mm to its side of the field
    centre and 300–900 mm below it (as on Table 1's rig), aimed within 100 mm of
    the centre; α is chosen so the field fills 60–95 % of the sensor. With
    ``distortion``, ``k0 ∈ ±0.005``, ``k1 ∈ ±0.05``, ``k2 ∈ ±0.15``, redrawn
    until Eq. 7 is invertible over the sensor and the field stays on it.

    Parameters
    ----------
    rng : numpy.random.Generator
    field_mm : ((float, float), (float, float))
        Field that both cameras must see, mm.

    Returns
    -------
    (CameraParams, CameraParams)
    """
    from .distortion import check_invertible
    from .errors import DistortionNotInvertibleError
    (x_lo, x_hi), (y_lo, y_hi) = field_mm
    cx, cy = 0.5 * (x_lo + x_hi), 0.5 * (y_lo + y_hi)
    corners = np.array([[x_lo, y_lo], [x_lo, y_hi], [x_hi, y_lo], [x_hi, y_hi]])
    cams = []
    for cid, side in ((1, -1.0), (2, 1.0)):
        g = 1 if cid == 1 else -1
        C = np.array([cx + side * rng.uniform(1000, 1600), cy - rng.uniform(300, 900)])
        d = np.array([cx, cy]) + rng.uniform(-100, 100, 2) - C
        theta = np.arctan2(g * d[1], g * d[0])
        s, c = np.sin(theta), np.cos(theta)
        A = np.array([[-s, c], [g * c, g * s]])
        t = -A @ C
        Pc = corners @ A.T + t
        x = Pc[:, 0] / Pc[:, 1]
        alpha = rng.uniform(0.6, 0.95) * 0.5 * width_px / (0.5 * np.ptp(x))
        u0 = 0.5 * (width_px - 1) - alpha * 0.5 * (x.min() + x.max()) + rng.uniform(-20, 20)
        cam = CameraParams(id=cid, alpha_px=alpha, u0_px=u0, theta_deg=np.degrees(theta),
                           tx_mm=t[0], tz_mm=t[1], width_px=width_px)
        while distortion:
            k = (rng.uniform(-0.005, 0.005), rng.uniform(-0.05, 0.05), rng.uniform(-0.15, 0.15))
            trial = cam.replace(k0=k[0], k1=k[1], k2=k[2])
            try:
                check_invertible(trial.k, *trial.xd_range())
            except DistortionNotInvertibleError:
                continue
            u = project(trial, corners[:, 0], corners[:, 1])
            if np.all((u > -0.5) & (u < width_px - 0.5)):
                cam = trial
                break
        cams.append(cam)
    return tuple(cams)


#: Inset of the placements' Y range from the field's edges, mm (see target_points).
#: 0: rows span the whole field. A 50 mm inset doubles the Cramér–Rao RMS at the
#: Table 2 points (X: 1.02 vs 0.53 mm at σ = 0.43 px), because the field's corners
#: are then outside the calibrated range of angles and Eq. 7's x̃⁵ term extrapolates.
ROW_INSET_MM = 0.0


def target_points(n_translations: int = 7, rods: int = 8, spacing_mm: float = 100.0,
                  field_mm=FIELD_MM, inset_mm: float = ROW_INSET_MM) -> pd.DataFrame:
    """Rod positions of ``n_translations`` placements of the straight target.

    Placement rule ("zigzag"): the rods lie along ``+X_w`` with ``spacing_mm``
    between neighbours. Placement ``j`` (0-based) sits at
    ``Y_w = linspace(Y_min + inset_mm, Y_max − inset_mm, n_translations)[j]``;
    its rod 0 is at ``X_w = X_min`` for even ``j`` and at
    ``X_max − (rods − 1)·spacing_mm`` for odd ``j``, so that successive
    placements alternate between the left and the right end of the field and
    together cover it. By default the rows span the whole field (``inset_mm =
    0``), corners included, so no test point needs extrapolation. The price:
    at ``Y_w = −400`` the cameras (at ``Y_w ≈ −600`` on Table 1's rig) see the
    far rods of a row only ~10 px apart for ~8 px wide images (sight lines still
    clear the neighbouring rod by ≥ 11.6 mm), so a detector may flag some as
    merged. With one placement (``n_translations = 1``) the target lies on
    ``Y_w = Y_min + inset_mm`` — a degenerate, collinear calibration (the paper
    needs n ≥ 2).

    Parameters
    ----------
    n_translations : int
        Number of placements n (≥ 1).
    rods : int
        Number of rods on the target (≥ 1).
    spacing_mm : float
        Distance between neighbouring rods, mm.
    field_mm : ((float, float), (float, float))
        ``((X_min, X_max), (Y_min, Y_max))``, mm.
    inset_mm : float
        Distance of the first and last rows from ``Y_min`` and ``Y_max``, mm.

    Returns
    -------
    pandas.DataFrame
        Columns ``translation, rod`` (int, 0-based) and ``X_w, Y_w`` (mm),
        ``n_translations · rods`` rows ordered by translation then rod.
    """
    if int(n_translations) < 1 or int(rods) < 1:
        raise InputError(f"need n_translations >= 1 and rods >= 1, got {n_translations}, {rods}")
    n, m = int(n_translations), int(rods)
    (x_lo, x_hi), (y_lo, y_hi) = field_mm
    y_lo, y_hi = y_lo + inset_mm, y_hi - inset_mm
    ys = np.linspace(y_lo, y_hi, n) if n > 1 else np.array([float(y_lo)])
    rod = np.arange(m)
    rows = []
    for j in range(n):
        x0 = x_lo if j % 2 == 0 else x_hi - (m - 1) * spacing_mm
        rows.append(pd.DataFrame({"translation": j, "rod": rod,
                                  "X_w": x0 + rod * float(spacing_mm),
                                  "Y_w": np.full(m, ys[j])}))
    return pd.concat(rows, ignore_index=True)


def observe(cameras, points_df: pd.DataFrame, sigma_px: float = 0.0, rng=None) -> pd.DataFrame:
    """Observations of target points by each camera (Eq. 2, 7, 8) plus pixel noise.

    Parameters
    ----------
    cameras : sequence of CameraParams
        The cameras (ids 1 and 2).
    points_df : pandas.DataFrame
        Columns ``X_w, Y_w`` (mm), optionally ``translation, rod``.
    sigma_px : float
        Standard deviation of i.i.d. Gaussian noise added to each ``u``, px.
    rng : numpy.random.Generator, optional
        Required when ``sigma_px > 0``.

    Returns
    -------
    pandas.DataFrame
        Columns ``camera, translation, rod, X_w, Y_w, u`` (the observations
        table of ``docs/conventions.md``), camera 1's rows first.
    """
    if sigma_px < 0 or not np.isfinite(sigma_px):
        raise InputError(f"sigma_px must be finite and >= 0, got {sigma_px}")
    if sigma_px > 0 and rng is None:
        raise InputError("observe: an rng is needed when sigma_px > 0")
    n = len(points_df)
    tr = points_df["translation"].to_numpy() if "translation" in points_df else np.zeros(n, int)
    rod = points_df["rod"].to_numpy() if "rod" in points_df else np.arange(n)
    X = points_df["X_w"].to_numpy(float)
    Y = points_df["Y_w"].to_numpy(float)
    out = []
    for cam in cameras:
        u = project(cam, X, Y)
        if sigma_px > 0:
            u = u + rng.normal(0.0, sigma_px, n)
        out.append(pd.DataFrame({"camera": cam.id, "translation": tr, "rod": rod,
                                 "X_w": X, "Y_w": Y, "u": u}))
    return pd.concat(out, ignore_index=True)


#: The 21 ground-truth test points of Table 2, shape (21, 2), ``(X_w, Y_w)`` mm.
TABLE2_POINTS = np.array([
    [-500.0, -400.0], [-500.0, 0.0], [-500.0, 400.0],
    [-300.0, -200.0], [-300.0, 0.0], [-300.0, 200.0],
    [-150.0, -100.0], [-150.0, 100.0],
    [0.0, -400.0], [0.0, -200.0], [0.0, 0.0], [0.0, 200.0], [0.0, 400.0],
    [150.0, -100.0], [150.0, 100.0],
    [300.0, -200.0], [300.0, 0.0], [300.0, 200.0],
    [500.0, -400.0], [500.0, 0.0], [500.0, 400.0],
])
TABLE2_POINTS.flags.writeable = False

# Table 2 as printed: per point, [4]'s (Ma et al. 2014) X, Y, dX, dY, then ours (Wang 2022).
_TABLE2_ROWS = [
    (-500.67, -400.52, -0.67, -0.52, -500.27, -399.36, -0.27, 0.64),
    (-501.13, -0.15, -1.13, -0.15, -500.81, -0.18, -0.81, -0.18),
    (-498.92, 400.63, 1.08, 0.63, -499.17, 399.98, 0.83, -0.02),
    (-301.41, -200.46, -1.41, -0.46, -300.37, -200.41, -0.37, -0.41),
    (-300.86, -0.69, -0.86, -0.69, -299.85, -0.29, 0.15, -0.29),
    (-299.64, 199.03, 0.36, -0.97, -299.99, 200.06, 0.01, 0.06),
    (-150.54, -100.02, -0.54, -0.02, -150.37, -100.36, -0.37, -0.36),
    (-151.06, 100.88, -1.06, 0.88, -150.51, 99.41, -0.51, -0.59),
    (-0.48, -400.11, -0.48, -0.11, 0.57, -400.07, 0.57, -0.07),
    (0.63, -200.26, 0.63, -0.26, 0.27, -199.53, 0.27, 0.47),
    (-0.47, -0.35, -0.47, -0.35, 0.02, 0.22, 0.02, 0.22),
    (-0.62, 199.24, -0.62, -0.76, -0.03, 199.88, -0.03, -0.12),
    (-0.51, 398.93, -0.51, -1.07, -0.18, 400.45, -0.18, 0.45),
    (149.54, -100.12, -0.46, -0.12, 150.36, -100.54, 0.36, -0.54),
    (149.23, 99.71, -0.77, -0.29, 149.94, 99.55, -0.06, -0.45),
    (299.31, -200.63, -0.69, -0.63, 299.85, -200.47, -0.15, -0.47),
    (300.18, -0.09, 0.18, -0.09, 300.39, -0.14, 0.39, -0.14),
    (300.92, 200.86, 0.92, 0.86, 300.35, 199.33, 0.35, -0.67),
    (499.46, -400.83, -0.54, -0.83, 499.61, -400.14, -0.39, -0.14),
    (500.60, -0.17, 0.60, -0.17, 500.73, -0.13, 0.73, -0.13),
    (500.89, 398.97, 0.89, -1.03, 499.16, 399.80, -0.84, -0.20),
]


def _table2_paper() -> pd.DataFrame:
    rows = []
    for i, r in enumerate(_TABLE2_ROWS):
        X_true, Y_true = TABLE2_POINTS[i]
        for method, (xm, ym, dx, dy) in (("wang2022", r[4:]), ("ma2014", r[:4])):
            rows.append({"point": i + 1, "method": method, "X_true": X_true, "Y_true": Y_true,
                         "X_meas": xm, "Y_meas": ym, "dX": dx, "dY": dy})
    return pd.DataFrame(rows)


#: The paper's Table 2, long format: ``point`` (1..21), ``method`` (``wang2022`` =
#: "our", ``ma2014`` = "[4]'s"), ``X_true, Y_true, X_meas, Y_meas, dX, dY`` (mm).
TABLE2_PAPER = _table2_paper()

#: The paper's summary rows of Table 2: ``method``, ``stat`` (``absmax`` = |Δ|max,
#: ``rms``), ``dX, dY`` (mm), as printed (not recomputed).
TABLE2_PAPER_SUMMARY = pd.DataFrame([
    {"method": "wang2022", "stat": "absmax", "dX": 0.84, "dY": 0.67},
    {"method": "wang2022", "stat": "rms", "dX": 0.449, "dY": 0.373},
    {"method": "ma2014", "stat": "absmax", "dX": 1.41, "dY": 1.07},
    {"method": "ma2014", "stat": "rms", "dX": 0.764, "dY": 0.619},
])

#: Table 1's published reprojection RMS per camera, px.
TABLE1_RMS_PX = (0.3968, 0.3991)
