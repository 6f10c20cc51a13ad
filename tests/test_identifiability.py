"""Identifiability report (calib.identifiability) on worlds where the answer is known."""

import math

import numpy as np
import pytest

import calib
from calib import synthetic
from calib.cli import main
from calib.errors import DegenerateDataError
from calib.identifiability import camera_identifiability, identifiability_report
from calib.model import PARAM_NAMES, jacobian_params

CAMS = synthetic.table1_rig()


def _report(field, spacing_mm, n=7):
    pts = synthetic.target_points(n, spacing_mm=spacing_mm, field_mm=field)
    return camera_identifiability(jacobian_params(CAMS[0], pts.X_w, pts.Y_w), 0.43, PARAM_NAMES)


def test_orthogonal_columns_are_perfectly_conditioned(rng):
    Q, _ = np.linalg.qr(rng.normal(size=(50, 4)))
    rep = camera_identifiability(Q * [1e3, 1.0, 1e-2, 7.0], 1.0, ("a", "b", "c", "d"))
    assert rep.condition == pytest.approx(1.0, abs=1e-9)   # scales do not matter
    np.testing.assert_allclose(rep.vif, 1.0, atol=1e-9)
    np.testing.assert_allclose(rep.correlation, np.eye(4), atol=1e-9)
    assert rep.poorly_determined == ()
    assert "every parameter is determined" in rep.sentence()


def test_vif_is_the_multiple_correlation_of_a_column_on_the_others(rng):
    A = rng.normal(size=(200, 3))
    J = np.column_stack([A, A[:, 0] + A[:, 1] + 0.05 * rng.normal(size=200)])
    rep = camera_identifiability(J, 1.0, ("a", "b", "c", "d"))
    for i in range(4):  # VIF_i = 1 / (1 - R_i^2) of the regression (no intercept) on the others
        y, X = J[:, i], np.delete(J, i, axis=1)
        resid = y - X @ np.linalg.lstsq(X, y, rcond=None)[0]
        r2 = 1 - resid @ resid / (y @ y)
        assert rep.vif[i] == pytest.approx(1 / (1 - r2), rel=1e-9)
    assert set(rep.poorly_determined) == {"a", "b", "d"}     # c is independent of the rest
    assert rep.vif[2] < 1.1


def test_degenerate_target_has_a_far_larger_condition_number():
    full = _report(synthetic.FIELD_MM, 100.0)
    thin = _report(((-500.0, 500.0), (-20.0, 20.0)), 100.0)    # rows 40 mm apart in Y
    patch = _report(((-100.0, 100.0), (-50.0, 50.0)), 25.0)    # a small patch of the field
    assert 1e5 < full.condition < 1e8                           # ~3e6 on Table 1 (docs/method.md)
    assert thin.condition > 100 * full.condition
    assert patch.condition > 1e6 * full.condition
    assert len(patch.poorly_determined) == 8 > len(full.poorly_determined)


def test_table1_rig_names_the_rotation_about_the_centre():
    """docs/method.md: u0, θ, tx and k0 move together; α and tz are determined."""
    rep = _report(synthetic.FIELD_MM, 100.0)
    assert set(rep.poorly_determined) == {"u0_px", "theta_rad", "tx_mm", "k0"}
    w = dict(zip(PARAM_NAMES, rep.weakest[0]))
    # a rotation about the projection centre: shift along the line (u0) against tx
    assert abs(w["u0_px"]) > 10 and abs(w["tx_mm"]) > 10 and w["u0_px"] * w["tx_mm"] < 0
    assert "u0_px, theta_deg, tx_mm, k0 are poorly determined" in rep.sentence()


def test_weakest_directions_are_1sigma_of_the_model_covariance(rng):
    obs = synthetic.observe(CAMS, synthetic.target_points(7), sigma_px=0.43, rng=rng)
    model = calib.calibrate(obs)
    rep = identifiability_report(model, obs, n_directions=3)
    to_deg = np.array([math.degrees(1.0) if n == "theta_rad" else 1.0 for n in PARAM_NAMES])
    for cam, C in zip(rep.cameras, model.covariance):
        Cd = C * np.outer(to_deg, to_deg)
        for w in cam.weakest:                 # on the 1σ ellipsoid of the covariance
            assert w @ np.linalg.solve(Cd, w) == pytest.approx(1.0, rel=1e-6)
        sd = np.sqrt(np.diag(C))
        np.testing.assert_allclose(cam.correlation, C / np.outer(sd, sd), atol=1e-6)
        assert cam.condition == pytest.approx(cam.eigenvalues[-1] / cam.eigenvalues[0])
    assert "condition number" in rep.text()


def test_ma2014_model_is_reported(rng):
    obs = synthetic.observe(CAMS, synthetic.target_points(7), sigma_px=0.43, rng=rng)
    rep = identifiability_report(calib.calibrate(obs, method="ma2014"), obs)
    assert rep.cameras[0].names == calib.calibrate(obs, method="ma2014").covariance_names
    assert "u0_px" in rep.cameras[0].poorly_determined


def test_parameter_without_effect_is_degenerate():
    J = np.ones((10, 2))
    J[:, 1] = 0.0
    with pytest.raises(DegenerateDataError, match="no effect"):
        camera_identifiability(J, 1.0, ("a", "b"))


def test_calibrate_cli_prints_the_report(tmp_path, capsys, rng):
    obs = synthetic.observe(CAMS, synthetic.target_points(7), sigma_px=0.43, rng=rng)
    obs.to_csv(tmp_path / "obs.csv", index=False)
    assert main(["calibrate", str(tmp_path / "obs.csv"), "--out", str(tmp_path / "m.json")]) == 0
    out = capsys.readouterr().out
    assert "condition number" in out and "poorly determined" in out
