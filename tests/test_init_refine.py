"""Initialisation (Eq. 10–13), refinement (Eq. 14) and the joint fit (Eq. 15)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.stats import chi2

from calib import calibrate, synthetic
from calib.errors import InputError
from calib.init_linear import init_camera
from calib.model import TABLE1, jacobian_params, project
from calib.observations import validate_observations
from calib.refine import refine_camera, refine_stereo, relative_pose
from calib.uncertainty import parameter_covariance

#: Size below which a parameter error counts as relative to this reference instead
#: (k ~ 0 would make a relative error meaningless): px, px, rad, mm, mm, 1, 1, 1.
REF = np.array([1e3, 1e3, 1.0, 1e3, 1e3, 1.0, 1.0, 1.0])


def _rel_err(cam, truth):
    p, q = cam.to_vector(), truth.to_vector()
    return np.max(np.abs(p - q) / np.maximum(np.abs(q), REF))


def _per_cam(cams, n=7, sigma=0.0, rng=None):
    return validate_observations(synthetic.observe(cams, synthetic.target_points(n), sigma, rng))


@pytest.mark.parametrize("cam", TABLE1, ids=["cam1", "cam2"])
def test_init_exact_without_distortion(cam):
    cam0 = cam.replace(k0=0.0, k1=0.0, k2=0.0)
    pts = synthetic.target_points(2)  # n = 2, the paper's minimum
    u = project(cam0, pts.X_w, pts.Y_w)
    got = init_camera(cam.id, pts.X_w, pts.Y_w, u)
    assert _rel_err(got, cam0) < 1e-9


def test_calibrate_exact_on_table1():
    model = calibrate(synthetic.observe(TABLE1, synthetic.target_points()))
    for got, truth in zip(model.cameras, TABLE1):
        assert _rel_err(got, truth) < 1e-9
    assert max(model.rms_px) < 1e-9


def test_calibrate_exact_on_table1_two_translations():
    # n = 2, the paper's minimum: JᵀJ has condition ~1e7 here, LM needs ~200 evaluations
    model = calibrate(synthetic.observe(TABLE1, synthetic.target_points(2)))
    for got, truth in zip(model.cameras, TABLE1):
        assert _rel_err(got, truth) < 1e-9


# n >= 3: with n = 2 some random rigs are so ill-conditioned that LM stalls (docs/method.md)
@given(st.integers(0, 2**32 - 1), st.integers(3, 9))
def test_calibrate_exact_on_random_rigs(seed, n):
    rig = synthetic.random_rig(np.random.default_rng(seed))
    model = calibrate(synthetic.observe(rig, synthetic.target_points(n)))
    for got, truth in zip(model.cameras, rig):
        assert _rel_err(got, truth) < 1e-9


def test_noisy_recovery_within_predicted_covariance(rng):
    # Normalised squared error e = Δpᵀ C⁻¹ Δp with C = σ²(JᵀJ)⁻¹ at the truth is χ²(8)
    # where the model is linear over the spread of the estimates: σ = 0.01 px here
    # (at 0.43 px the u0–θ–tx–k0 valley is curved: docs/method.md). 40 trials × 2
    # cameras: each e below the 99.99 % quantile, the mean within 4 standard errors
    # (the std of a mean of 80 χ²(8) values is sqrt(16/80) = 0.45).
    sigma = 0.01
    pts = synthetic.target_points()
    C = {c.id: parameter_covariance(jacobian_params(c, pts.X_w, pts.Y_w), sigma_px=sigma)[0]
         for c in TABLE1}
    e = []
    for _ in range(40):
        per = _per_cam(TABLE1, sigma=sigma, rng=rng)
        for cam in TABLE1:
            X, Y, u = per[cam.id]
            d = refine_camera(init_camera(cam.id, X, Y, u), X, Y, u).camera.to_vector() \
                - cam.to_vector()
            e.append(d @ np.linalg.solve(C[cam.id], d))
    e = np.array(e)
    assert e.max() < chi2.ppf(0.9999, 8)
    assert abs(e.mean() - 8) < 4 * np.sqrt(16 / e.size)


def test_residuals_at_paper_noise(rng):
    # At σ = 0.43 px: SSR/σ² ~ χ²(N − 8) = χ²(48) at the optimum; mean of 80 values has
    # standard error sqrt(96/80) = 1.1, so 4σ = 4.4.
    sigma = 0.43
    ssr = []
    for _ in range(40):
        per = _per_cam(TABLE1, sigma=sigma, rng=rng)
        for cid in (1, 2):
            X, Y, u = per[cid]
            f = refine_camera(init_camera(cid, X, Y, u), X, Y, u)
            ssr.append(f.residuals_px @ f.residuals_px / sigma**2)
    assert abs(np.mean(ssr) - 48) < 4 * np.sqrt(96 / len(ssr))


def test_joint_fit_equals_per_camera_fits_when_coplanar(rng):
    # Eq. 15 with (R, T) free has the same 16 DOF as two cameras: the cost separates.
    per = _per_cam(TABLE1, sigma=0.43, rng=rng)
    fits = [refine_camera(init_camera(c, *per[c]), *per[c]) for c in (1, 2)]
    # start the joint fit away from the optimum, so that it has work to do
    start = [f.camera.replace(alpha_px=f.camera.alpha_px + 3, tx_mm=f.camera.tx_mm - 2,
                              k1=0.0) for f in fits]
    joint = refine_stereo(*start, per[1], per[2])
    assert joint.nfev > 3
    # Same optimum. The u0–θ–tx–k0 valley is so flat (σ_u0 ≈ 40 px) that double
    # precision fixes a point on it only to ~1e-7 σ (a cost change of ~eps), so
    # parameters are compared in units of their standard deviation, costs to 1e-12.
    for j, f in zip(joint.cameras, fits):
        C, _ = parameter_covariance(f.jacobian, f.residuals_px)
        z = (j.to_vector() - f.camera.to_vector()) / np.sqrt(np.diag(C))
        assert np.all(np.abs(z) < 1e-6), z
    for j, f in zip(joint.rms_px, fits):
        assert abs(j - f.rms_px) < 1e-12 * f.rms_px
    # the (R, T) parametrisation maps back to camera 2's own pose (Eq. 15, R = R2 R1ᵀ)
    phi, T = relative_pose(*joint.cameras)
    assert abs(joint.phi_rad - phi) < 1e-12
    np.testing.assert_allclose(joint.T_mm, T, rtol=1e-12)
    # noise-free: both are the truth to 1e-9
    exact = _per_cam(TABLE1)
    start = [c.replace(alpha_px=c.alpha_px + 3, tx_mm=c.tx_mm - 2, k1=0.0) for c in TABLE1]
    for got, truth in zip(refine_stereo(*start, exact[1], exact[2]).cameras, TABLE1):
        assert _rel_err(got, truth) < 1e-9


def test_joint_fit_with_baseline_constraint(rng):
    per_exact = _per_cam(TABLE1)
    _, T_true = relative_pose(*TABLE1)
    b_true = float(np.linalg.norm(T_true))
    # noise-free, true baseline: the truth is the optimum
    start = [c.replace(k0=0.0, k1=0.0, k2=0.0, alpha_px=c.alpha_px + 2) for c in TABLE1]
    fit = refine_stereo(*start, per_exact[1], per_exact[2], baseline_mm=b_true)
    for got, truth in zip(fit.cameras, TABLE1):
        assert _rel_err(got, truth) < 1e-9
    # noisy, wrong baseline: |T| held exactly, the cost can only grow (the cameras couple)
    per = _per_cam(TABLE1, sigma=0.43, rng=rng)
    free = refine_stereo(*TABLE1, per[1], per[2])
    tied = refine_stereo(*free.cameras, per[1], per[2], baseline_mm=b_true + 5.0)
    assert abs(np.linalg.norm(tied.T_mm) - (b_true + 5.0)) < 1e-9
    assert tied.cost > free.cost
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="baseline_mm"):
            refine_stereo(*TABLE1, per[1], per[2], baseline_mm=bad)


def test_fit_reports(rng):
    model = calibrate(synthetic.observe(TABLE1, synthetic.target_points(), 0.43, rng))
    for key in ("camera1", "camera2", "joint"):
        info = model.fit_info[key]
        assert info["status"] > 0 and info["nfev"] >= 1
    # 56 points, 8 parameters: RMS ≈ σ sqrt(48/56)
    assert all(0.25 < r < 0.55 for r in model.rms_px)
    assert model.n_points == (56, 56)
