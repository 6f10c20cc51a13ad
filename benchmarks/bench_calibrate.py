"""Benchmark: full stereo calibration against a plain least-squares solve.

Times, on Table 1's rig with 2 cameras × 56 points (n = 7, σ = 0.43 px):

* ``calibrate_arrays`` — linear init (Eq. 10–13), both per-camera LM fits with the
  analytic Jacobian (Eq. 14), the joint fit (Eq. 15), lens checks and covariances;
* ``calibrate`` — the same plus checking the pandas observations table;
* the baseline: for each camera one plain ``scipy.optimize.least_squares(method="lm")``
  from the same start with a 2-point finite-difference Jacobian and the same
  tolerances (no joint fit, no covariance), run in the same process;
* ``calibrate(..., estimate_placement=True)`` (``wang2022p``, issue 15: the placements
  fitted with the cameras) beside ``calibrate`` (wang2022) on the same table, with σ
  estimated and with σ given (the experiments' case), and with S stated (0.5 mm) and
  estimated (``"auto"``, :mod:`calib.placement_prior`). Target: ≤ 2× wang2022's time.

Prints the median of many repeats, and the ratios. Target: ``calibrate_arrays``
below 3 ms and no slower than the plain solve.

    .venv/bin/python benchmarks/bench_calibrate.py [--repeats 300]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import least_squares
from timing import median_time, paired_times

from calib import calibrate, synthetic
from calib.defaults import DEFAULT_SIGMA_PX
from calib.init_linear import init_camera
from calib.observations import validate_observations
from calib.refine import LM_TOL, residual_jacobian
from calib.stereo import calibrate_arrays


def _residual_only(p, g, X, Y, u):
    return residual_jacobian(p, g, X, Y, u, want_jac=False)[0]


def plain_solve(per_camera):
    out = []
    for cid in (1, 2):
        X, Y, u = per_camera[cid]
        p0 = init_camera(cid, X, Y, u).to_vector()
        g = 1 if cid == 1 else -1
        res = least_squares(_residual_only, p0, args=(g, X, Y, u), jac="2-point",
                            method="lm", x_scale="jac", **LM_TOL)
        out.append(res)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=300)
    args = ap.parse_args(argv)
    obs = synthetic.observe(synthetic.table1_rig(), synthetic.target_points(),
                            DEFAULT_SIGMA_PX,
                            np.random.default_rng(20220621))
    per = validate_observations(obs)
    model = calibrate_arrays(per)
    plain = plain_solve(per)
    rms_plain = [float(np.sqrt(np.mean(r.fun**2))) for r in plain]
    print(f"problem: 2 cameras x {per[1][0].size} points; RMS ours {model.rms_px[0]:.6f}, "
          f"{model.rms_px[1]:.6f} px; plain {rms_plain[0]:.6f}, {rms_plain[1]:.6f} px; "
          f"nfev ours {model.fit_info['camera1']['nfev']}+{model.fit_info['camera2']['nfev']}"
          f"+{model.fit_info['joint']['nfev']}, plain {plain[0].nfev}+{plain[1].nfev}")
    t_full = median_time(lambda: calibrate_arrays(per), args.repeats)
    t_df = median_time(lambda: calibrate(obs), args.repeats)
    t_plain = median_time(lambda: plain_solve(per), args.repeats)
    print(f"full calibration (calibrate_arrays): {t_full * 1e3:8.3f} ms  (target < 3 ms)")
    print(f"calibrate(DataFrame)               : {t_df * 1e3:8.3f} ms")
    print(f"plain least_squares, 2-point FD    : {t_plain * 1e3:8.3f} ms")
    print(f"ratio full / plain                 : {t_full / t_plain:8.3f}  (target <= 1)")
    print(f"ratio calibrate(DataFrame) / plain : {t_df / t_plain:8.3f}")
    for S in (0.5, "auto"):
        for what, kw in (("sigma estimated", {}),
                         ("sigma given    ", {"sigma_px": DEFAULT_SIGMA_PX})):
            t_w, t_p, r = paired_times(
                lambda kw=kw: calibrate(obs, **kw),
                lambda kw=kw, S=S: calibrate(obs, estimate_placement=True,
                                             placement_sigma_mm=S, **kw), args.repeats)
            print(f"wang2022 / wang2022p S={S!s:4}, {what}: {t_w * 1e3:8.3f} / "
                  f"{t_p * 1e3:8.3f} ms, median paired ratio {np.median(r):6.3f}  (target <= 2)")


if __name__ == "__main__":
    main()
