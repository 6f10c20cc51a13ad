"""Helpers shared by several test modules (no test imports another test module)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pandas as pd
from scipy import special

from calib import horner, lens
from calib.model import TABLE1, H_from_params, project
from calib.triangulate import (
    PARALLEL_SIN_TOL,
    Status,
    camera_pack,
    check_on_invalid,
    finish_pairs,
    pair_arrays,
)

#: Table 1's cameras without Eq. 7 distortion, and Ma-style cubic lenses: an ma2014 truth.
MA_CAMS = tuple(c.replace(k0=0.0, k1=0.0, k2=0.0) for c in TABLE1)
MA_TRUE_COEFFS = (np.array([0.0, 1.0, 0.004, -0.05, 0.0, 0.0]),
                  np.array([0.0, 1.0, -0.003, -0.03, 0.0, 0.0]))


def undistort_reference(cam, coeffs, xd):
    """A lens inverse independent of calib.lens.invert_point: bisection + Newton polish
    (:func:`calib.horner.invert_bisect`, numpy's rounding) in the sensor's bracket."""
    c = lens.eq7_coeffs(cam.k) if coeffs is None else np.asarray(coeffs, dtype=float)
    s = lens.camera_setup(cam, c)
    return horner.invert_bisect(c, xd, s.b_lo, s.b_hi)


def triangulate_reference(cam1, cam2, u1_px, u2_px, lens_coeffs1=None, lens_coeffs2=None,
                          on_invalid="raise", return_status=False):
    """Plain-numpy :func:`calib.triangulate.triangulate`, evaluating Eq. 16 literally.

    Same arguments, results and invalid-pair rules. The undistorted pixels
    ``u_k = alpha_k x̃_k + u0_k`` (Eq. 8) go into Eq. 16 with H of Eq. 3 from
    :func:`calib.model.H_from_params` (scaled so ``h23 = tz``).
    """
    check_on_invalid(on_invalid)
    cams = (cam1, cam2)
    lenses = []
    for cam, c in zip(cams, (lens_coeffs1, lens_coeffs2)):
        camera_pack(cam, c)                          # same input checks
        lenses.append(lens.eq7_coeffs(cam.k) if c is None else c)
    u1, u2, shape = pair_arrays(u1_px, u2_px)
    st = np.zeros(u1.size, dtype=np.int8)
    fin = np.isfinite(u1) & np.isfinite(u2)
    st[~fin] = Status.NONFINITE
    on = np.ones(u1.size, dtype=bool)
    usable = np.ones(u1.size, dtype=bool)
    for cam, c, u in zip(cams, lenses, (u1, u2)):
        on &= (u >= -0.5) & (u <= cam.width_px - 0.5)
        u_lo, u_hi = lens.usable_u_range(cam, c)
        usable &= (u >= u_lo) & (u <= u_hi)
    st[fin & ~on] = Status.OFF_SENSOR
    st[fin & on & ~usable] = Status.NOT_INVERTIBLE
    ok = st == Status.OK
    x = []
    for cam, c, u in zip(cams, (lens_coeffs1, lens_coeffs2), (u1, u2)):
        xk = np.full(u.size, np.nan)
        xk[ok] = undistort_reference(cam, c, (u[ok] - cam.u0_px) / cam.alpha_px)
        x.append(xk)
    ua, ub = (cam.alpha_px * xk + cam.u0_px for cam, xk in zip(cams, x))   # Eq. 8
    h, hh = H_from_params(cam1), H_from_params(cam2)
    den = ((ua * h[3] - h[0]) * (ub * hh[4] - hh[1])
           - (ua * h[4] - h[1]) * (ub * hh[3] - hh[0]))
    b1, b2 = h[2] - ua * h[5], hh[2] - ub * hh[5]
    with np.errstate(divide="ignore", invalid="ignore"):                   # Eq. 16
        X = ((ub * hh[4] - hh[1]) * b1 + (-ua * h[4] + h[1]) * b2) / den
        Y = ((-ub * hh[3] + hh[0]) * b1 + (ua * h[3] - h[0]) * b2) / den
    # |h_k row 1 − u h_k row 2| = alpha_k √(1 + x_k²) because h21² + h22² = 1
    sin = np.abs(den) / (cam1.alpha_px * cam2.alpha_px
                         * np.sqrt((1 + x[0] ** 2) * (1 + x[1] ** 2)))
    st[ok & (sin < PARALLEL_SIN_TOL)] = Status.PARALLEL
    ok = st == Status.OK
    Zc1, Zc2 = h[3] * X + h[4] * Y + h[5], hh[3] * X + hh[4] * Y + hh[5]
    st[ok & ((Zc1 <= 0) | (Zc2 <= 0))] = Status.BEHIND
    X[st != 0] = np.nan
    Y[st != 0] = np.nan
    return finish_pairs(X, Y, st, shape, on_invalid, return_status, u1, u2, cams)


# -- synthetic line images (test_detect, test_cli_detect) ------------------------------------

def gauss_px(W, c, s, area):
    """Gaussian of the given area, centre c, sigma s (px), integrated over each pixel."""
    x = np.arange(W)
    r = math.sqrt(2.0) * s
    return 0.5 * area * (special.erf((x + 0.5 - c) / r) - special.erf((x - 0.5 - c) / r))


def noisy_image(mean_e, rows, read_e, rng):
    return rng.poisson(np.broadcast_to(mean_e, (rows, mean_e.size))) + rng.normal(
        0.0, read_e, (rows, mean_e.size))


def rod_image(u_list, W=2048, rows=20, rng=None, area=3000.0):
    mean_e = 25 + sum((gauss_px(W, u, 1.6, area) for u in u_list), np.zeros(W))
    if rng is None:
        return mean_e
    return noisy_image(mean_e, rows, 3.0, rng)


def make_dir(root, *, rig=True, n_translations=3, drop=(), rng=None, ext="png"):
    """A rendered-like directory: 16-bit PNGs, targets.csv and (optionally) rig.json."""
    from calib.modelfile import cameras_to_json
    from calib.synthetic import target_points

    rng = rng or np.random.default_rng(5)
    root.mkdir(parents=True, exist_ok=True)
    targets = target_points(n_translations=n_translations)
    targets.to_csv(root / "targets.csv", index=False)
    if rig:
        cameras_to_json(TABLE1, root / "rig.json")
    truth = []
    for cam in TABLE1:
        for t in range(n_translations):
            tg = targets[targets["translation"] == t]
            u = project(cam, tg["X_w"].to_numpy(), tg["Y_w"].to_numpy())
            keep = [r for r in range(len(u)) if (cam.id, t, r) not in drop]
            img = np.clip(np.rint(noisy_image(rod_image(u[keep], area=8000.0), 30, 3.0, rng)),
                          0, 4095).astype(np.uint16)
            cv2.imwrite(str(root / f"cam{cam.id}_t{t:02d}.{ext}"), img)
            truth += [(cam.id, t, r, u[r]) for r in keep]
    return pd.DataFrame(truth, columns=["camera", "translation", "rod", "u_true"])


def exit_status(main, argv) -> int:
    """``main(argv)``'s exit status, argparse's usage errors (SystemExit) included."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code
