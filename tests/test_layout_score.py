"""Layout scoring (calib.layout_score) and the bias propagation it rests on
(calib.uncertainty.propagate_bias, calibration_errors)."""

import numpy as np
import pytest

import calib
from calib import synthetic
from calib.layout_bias import LoneTable, row_bias
from calib.layout_score import field_grid, lone_bias, predicted_rms, score_layout
from calib.model import project
from calib.plan_rig import layout_points, read_rig, rig_placement, zigzag_placement
from calib.uncertainty import (
    calibration_errors,
    parameter_covariance,
    point_covariance,
    propagate_bias,
    sigma_xy,
)

RIG = read_rig()
TP = synthetic.TABLE2_POINTS


def _zigzag_bias():
    pts = layout_points(RIG, zigzag_placement(RIG))
    X, Y = pts.X_w.to_numpy(), pts.Y_w.to_numpy()
    b = np.concatenate([row_bias(RIG.cameras, RIG.illumination, X[j:j + 8], Y[j:j + 8])[0]
                        for j in range(0, X.size, 8)], axis=1)
    return pts, X, Y, b


def test_propagated_bias_is_the_derivative_of_the_calibration():
    """Calibrate (the real pipeline, Eq. 14 LM) on noise-free data plus eps x the model's
    detection bias, measure Table 2's points from pixels plus eps x their own bias: the
    error over eps converges to propagate_bias linearly in eps (a finite-difference check
    of a first-order formula: the remainder is O(eps))."""
    pts, X, Y, b = _zigzag_bias()
    e = lone_bias(RIG, TP[:, 0], TP[:, 1])
    pred = propagate_bias(RIG.cameras, X, Y, b, TP[:, 0], TP[:, 1], e)
    obs = synthetic.observe(RIG.cameras, pts)
    rem = []
    for eps in (0.1, 0.01):
        o = obs.copy()
        for k, cam in enumerate(RIG.cameras):
            sel = o.camera == cam.id
            idx = o.loc[sel, "translation"].to_numpy() * 8 + o.loc[sel, "rod"].to_numpy()
            o.loc[sel, "u"] = o.loc[sel, "u"].to_numpy() + eps * b[k, idx]
        model = calib.calibrate(o, sigma_px=0.1)
        u = [project(cam, TP[:, 0], TP[:, 1]) + eps * e[k] for k, cam in enumerate(RIG.cameras)]
        Xm, Ym = model.measure(u[0], u[1])
        rem.append(np.abs(np.column_stack([Xm - TP[:, 0], Ym - TP[:, 1]]) / eps - pred).max())
    assert np.abs(pred).max() > 1.0                 # a real effect: mm at the field's corners
    # measured: 0.0109 and 0.00108 mm; linear convergence gives a ratio of 10
    assert rem[1] < 2e-3 and 5 < rem[0] / rem[1] < 20, rem


def test_a_bias_the_model_absorbs_moves_no_point():
    """A constant bias on every observation, calibration and measured pair alike, is a
    shift of u0 (Eq. 7): it moves no measured point (exact, to rounding)."""
    pts, X, Y, _ = _zigzag_bias()
    c = np.full((2, X.size), 0.3)
    d = propagate_bias(RIG.cameras, X, Y, c, TP[:, 0], TP[:, 1], np.full((2, len(TP)), 0.3))
    assert np.abs(d).max() < 1e-9
    d0 = propagate_bias(RIG.cameras, X, Y, c, TP[:, 0], TP[:, 1])    # the pair unbiased
    assert np.abs(d0).max() > 0.1


def test_calibration_errors_sigma_is_the_propagated_covariance():
    """One SVD per camera gives what parameter_covariance + point_covariance give."""
    pts, X, Y, b = _zigzag_bias()
    covs = [parameter_covariance(calib.model.jacobian_params(c, X, Y), sigma_px=0.43)[0]
            for c in RIG.cameras]
    ref = np.column_stack(sigma_xy(point_covariance(RIG.cameras, covs, TP[:, 0], TP[:, 1])))
    sig, shift = calibration_errors(RIG.cameras, X, Y, TP[:, 0], TP[:, 1], 0.43, b)
    np.testing.assert_allclose(sig, ref, rtol=1e-9)
    np.testing.assert_allclose(shift, propagate_bias(RIG.cameras, X, Y, b, TP[:, 0], TP[:, 1]),
                               rtol=0, atol=1e-12)


def test_lone_table_interpolates_the_model():
    lt = LoneTable(RIG.cameras, RIG.illumination, *RIG.field_mm)
    rng = np.random.default_rng(0)
    X, Y = rng.uniform(-500, 500, 30), rng.uniform(-400, 400, 30)
    exact = lone_bias(RIG, X, Y)
    assert np.ptp(exact, axis=1).min() > 0.5                 # it varies over the field
    assert np.abs(lt(X, Y) - exact).max() < 0.003            # measured 0.0011 px (60 points)


def test_uncorrected_error_counts_the_bias_and_corrected_does_not():
    zz = score_layout(RIG, zigzag_placement(RIG), gap_px=10.0)
    plain = score_layout(RIG, zigzag_placement(RIG), gap_px=10.0, bias_fn=None)
    f, g = zz.figures, plain.figures
    for k in ("mean_sigma_X_mm", "max_sigma_Y_mm"):
        assert f[k] == pytest.approx(g[k], rel=1e-12)
    assert g["mean_error_X_mm"] == pytest.approx(g["mean_sigma_X_mm"], rel=1e-12)
    assert f["mean_error_X_mm"] > 1.5 * f["mean_sigma_X_mm"]   # the grazed row's shadow
    s = zz.sigma
    np.testing.assert_allclose(s.error_X, np.hypot(s.sigma_X, s.bias_X), rtol=1e-12)


def test_the_reference_penalty_grows_with_the_excess():
    P = rig_placement(RIG)
    base = score_layout(RIG, P, gap_px=10.0, bias_limit_px=1.0)
    same = score_layout(RIG, P, gap_px=10.0, bias_limit_px=1.0, reference=base.figures)
    assert same.objective == base.objective                 # not worse: no penalty
    ups = [score_layout(RIG, P, gap_px=10.0, bias_limit_px=1.0,
                        reference={k: f * v for k, v in base.figures.items()}).objective
           - base.objective for f in (0.9, 0.8)]
    assert ups[0] > 0 and ups[1] / ups[0] == pytest.approx((1 / 0.8 - 1) / (1 / 0.9 - 1))


def test_field_grid_cache_changes_nothing():
    P = zigzag_placement(RIG)
    a = score_layout(RIG, P, gap_px=10.0)
    b = score_layout(RIG, P, gap_px=10.0, field=field_grid(RIG))
    assert a.figures == b.figures and a.objective == b.objective


def test_predicted_rms_combines_the_parts():
    P = rig_placement(RIG)
    p = predicted_rms(RIG, P, TP[:, 0], TP[:, 1], 0.06)
    q = predicted_rms(RIG, P, TP[:, 0], TP[:, 1], 0.12)
    assert q["corrected_X_mm"] == pytest.approx(2 * p["corrected_X_mm"], rel=1e-12)  # σ-linear
    assert p["uncorrected_X_mm"] > p["corrected_X_mm"] and p["uncorrected_Y_mm"] > \
        p["corrected_Y_mm"]
