"""Initialisation (Eq. 10–13), refinement (Eq. 14) and the joint fit (Eq. 15)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.stats import chi2

from calib import calibrate, synthetic
from calib.init_linear import init_camera
from calib.model import TABLE1, project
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
    # to first order. 40 trials × 2 cameras: each e below the 99.99 % quantile, and the
    # mean within 4 standard errors (std of a χ²(8) mean over 80 is sqrt(16/80) = 0.45).
    sigma = 0.43
    pts = synthetic.target_points()
    C = {}
    for cam in TABLE1:
        from calib.model import jacobian_params
        C[cam.id] = parameter_covariance(jacobian_params(cam, pts.X_w, pts.Y_w),
                                         sigma_px=sigma)[0]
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


def test_joint_fit_equals_per_camera_fits_when_coplanar(rng):
    # Eq. 15 with (R, T) free has the same 16 DOF as two cameras: the cost separates.
    per = _per_cam(TABLE1, sigma=0.43, rng=rng)
    fits = [refine_camera(init_camera(c, *per[c]), *per[c]) for c in (1, 2)]
    # start the joint fit away from the optimum, so that it has work to do
    start = [f.camera.replace(alpha_px=f.camera.alpha_px + 3, tx_mm=f.camera.tx_mm - 2,
                              k1=0.0) for f in fits]
    joint = refine_stereo(*start, per[1], per[2])
    assert joint.nfev > 3
    for j, f in zip(joint.cameras, fits):
        assert _rel_err(j, f.camera) < 1e-9
    for j, f in zip(joint.rms_px, fits):
        assert abs(j - f.rms_px) < 1e-12
    phi, T = relative_pose(fits[0].camera, fits[1].camera)
    assert abs(joint.phi_rad - phi) < 1e-9
    np.testing.assert_allclose(joint.T_mm, T, rtol=1e-9)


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


def test_fit_reports(rng):
    model = calibrate(synthetic.observe(TABLE1, synthetic.target_points(), 0.43, rng))
    for key in ("camera1", "camera2", "joint"):
        info = model.fit_info[key]
        assert info["status"] > 0 and info["nfev"] >= 1
    # 56 points, 8 parameters: RMS ≈ σ sqrt(48/56)
    assert all(0.25 < r < 0.55 for r in model.rms_px)
    assert model.n_points == (56, 56)
