"""The Ma et al. (2014) baseline: protocol, own-model recovery, Table-1 data, bad input."""

import numpy as np
import pandas as pd
import pytest

from calib import synthetic
from calib.baselines import ma2014
from calib.errors import DegenerateDataError, InputError, RigError
from calib.model import TABLE1, project
from tests.helpers import MA_CAMS as CAMS
from tests.helpers import MA_TRUE_COEFFS as TRUE_COEFFS


def own_model_obs(points):
    X, Y = points["X_w"].to_numpy(), points["Y_w"].to_numpy()
    return pd.concat([pd.DataFrame({"camera": cam.id, "X_w": X, "Y_w": Y,
                                    "u": project(cam, X, Y, lens_coeffs=c)})
                      for cam, c in zip(CAMS, TRUE_COEFFS)], ignore_index=True)


def test_special_locations_protocol():
    pts = ma2014.special_locations()
    assert list(pts.columns) == ["translation", "rod", "X_w", "Y_w"] and len(pts) == 15
    assert (pts["rod"] == 0).all() and sorted(pts["translation"]) == list(range(15))
    assert pts["X_w"].between(-500, 500).all() and pts["Y_w"].between(-400, 400).all()
    assert sorted(set(pts["Y_w"])) == [-400.0, 0.0, 400.0]
    ma2014.check_no_occlusion(pts)                       # clears by >= 0.25 deg from both
    for cam in TABLE1:
        u = project(cam, pts["X_w"], pts["Y_w"])
        assert np.all((u > 0) & (u < cam.width_px - 1))
    # the plain 5 x 3 grid does not: that is why the middle row is staggered
    X, Y = np.meshgrid(np.linspace(-500, 500, 5), [-400.0, 0.0, 400.0])
    plain = pd.DataFrame({"X_w": X.ravel(), "Y_w": Y.ravel()})
    with pytest.raises(RigError, match="hides"):
        ma2014.check_no_occlusion(plain)


def test_recovers_its_own_noise_free_model():
    pts = ma2014.special_locations()
    fit = ma2014.fit(own_model_obs(pts), converge=True)
    for cam, c, got, got_c in zip(CAMS, TRUE_COEFFS, fit.cameras, fit.lens_coeffs):
        want = cam.to_vector()[:5]
        np.testing.assert_allclose(got.to_vector()[:5], want, rtol=1e-8, atol=1e-9)
        assert got.k == (0.0, 0.0, 0.0)
        np.testing.assert_allclose(got_c, c, rtol=0, atol=1e-9)
    assert max(fit.rms_px) < 1e-8 and fit.n_points == (15, 15)
    P = synthetic.TABLE2_POINTS
    u1 = project(CAMS[0], P[:, 0], P[:, 1], lens_coeffs=TRUE_COEFFS[0])
    u2 = project(CAMS[1], P[:, 0], P[:, 1], lens_coeffs=TRUE_COEFFS[1])
    X, Y = fit.measure(u1, u2)
    assert np.abs(X - P[:, 0]).max() < 1e-9 and np.abs(Y - P[:, 1]).max() < 1e-9
    np.testing.assert_allclose(fit.project(2, P[:, 0], P[:, 1]), u2, rtol=0, atol=1e-8)
    for C in fit.covariance:
        assert C.shape == (7, 7) and np.abs(C).max() < 1e-12    # zero residuals: zero spread


def test_plain_alternation_moves_towards_the_fixed_point():
    obs = own_model_obs(ma2014.special_locations())
    rms = [max(ma2014.fit(obs, n_alternations=n).rms_px) for n in (1, 2, 5)]
    assert rms[0] > rms[1] > rms[2]


def test_table1_eq7_data(capsys):
    """Table 1's rig (Eq. 7, with its x̃⁵ term) through the 15-location protocol, no noise."""
    obs = synthetic.observe(TABLE1, ma2014.special_locations())
    P = synthetic.TABLE2_POINTS
    u1, u2 = project(TABLE1[0], P[:, 0], P[:, 1]), project(TABLE1[1], P[:, 0], P[:, 1])
    err = {}
    for degree in (1, 3):
        fit = ma2014.fit(obs, degree=degree)
        X, Y = fit.measure(u1, u2)
        err[degree] = (np.abs(X - P[:, 0]).max(), np.abs(Y - P[:, 1]).max(),
                       np.sqrt(np.mean((X - P[:, 0]) ** 2)), np.sqrt(np.mean((Y - P[:, 1]) ** 2)))
        with capsys.disabled():
            print(f"\nma2014 degree {degree}, Table-1 Eq. 7 data, no noise: |dX|max "
                  "{:.3f} |dY|max {:.3f} RMS X {:.3f} Y {:.3f} mm".format(*err[degree]),
                  f"reprojection RMS {fit.rms_px[0]:.3f}, {fit.rms_px[1]:.3f} px")
        C = fit.covariance[0]
        assert C.shape == (5 + degree - 1,) * 2 and np.allclose(C, C.T)
        assert np.all(np.linalg.eigvalsh(C) > -1e-12 * np.abs(C).max())
    assert max(err[3][:2]) < max(err[1][:2])             # the polynomial helps


@pytest.mark.parametrize("kwargs, match", [
    (dict(degree=0), "degree"), (dict(degree=6), "degree"), (dict(degree=True), "degree"),
    (dict(degree=2.0), "degree"), (dict(n_alternations=0), "n_alternations"),
])
def test_bad_settings(kwargs, match):
    obs = synthetic.observe(TABLE1, ma2014.special_locations())
    with pytest.raises(InputError, match=match):
        ma2014.fit(obs, **kwargs)


def test_bad_observations():
    obs = synthetic.observe(TABLE1, ma2014.special_locations())
    with pytest.raises(InputError, match="camera 2"):
        ma2014.fit(obs[obs["camera"] == 1])
    with pytest.raises(InputError, match="column"):
        ma2014.fit(obs.rename(columns={"u": "U"}))
    few = synthetic.observe(TABLE1, ma2014.special_locations().iloc[:9])
    with pytest.raises(DegenerateDataError, match="9 parameters"):
        ma2014.fit(few, degree=5)


@pytest.mark.parametrize("degree", [3, 5])
def test_jacobians_match_finite_differences(degree):
    P = synthetic.TABLE2_POINTS
    for cam, c in zip(CAMS, TRUE_COEFFS):
        c = c.copy()
        c[4:degree + 1] = 0.01                  # exercise every free term up to c_d
        J, Jw = ma2014.jacobians(cam, c, P[:, 0], P[:, 1], degree)
        assert J.shape == (21, 5 + degree - 1) and Jw.shape == (21, 2)
        v = np.r_[cam.to_vector()[:5], c[2:degree + 1]]
        steps = np.r_[1e-3, 1e-3, 1e-7, 1e-3, 1e-3, np.full(degree - 1, 1e-6)]

        def u_of(w, X=P[:, 0], Y=P[:, 1], cam=cam):
            cw = cam.replace(alpha_px=w[0], u0_px=w[1], theta_deg=np.degrees(w[2]),
                             tx_mm=w[3], tz_mm=w[4])
            return project(cw, X, Y, lens_coeffs=np.r_[0.0, 1.0, w[5:], np.zeros(5 - degree)])
        for i, h in enumerate(steps):
            e = np.zeros_like(v)
            e[i] = h
            fd = (u_of(v + e) - u_of(v - e)) / (2 * h)
            np.testing.assert_allclose(J[:, i], fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
        for j, (dX, dY) in enumerate(((1e-3, 0.0), (0.0, 1e-3))):
            fd = (u_of(v, P[:, 0] + dX, P[:, 1] + dY)
                  - u_of(v, P[:, 0] - dX, P[:, 1] - dY)) / 2e-3
            np.testing.assert_allclose(Jw[:, j], fd, rtol=1e-6, atol=1e-9)


def test_covariance_with_given_sigma():
    obs = own_model_obs(ma2014.special_locations())
    fit = ma2014.fit(obs, sigma_px=(0.5, 0.25))
    assert fit.sigma_px == (0.5, 0.25)
    for cam, c, C, s in zip(fit.cameras, fit.lens_coeffs, fit.covariance, fit.sigma_px):
        J = ma2014.jacobians(cam, c, obs.X_w[:15], obs.Y_w[:15])[0]
        d = np.sqrt(np.einsum("ij,ij->j", J, J))
        ref = s**2 * np.linalg.inv((J / d).T @ (J / d)) / np.outer(d, d)   # σ² (JᵀJ)⁻¹
        scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
        assert np.all(np.abs(C - ref) <= 1e-7 * scale)       # cond(JᵀJ) ~ 2e8 (the valley)
    with pytest.raises(InputError, match="sigma_px"):
        ma2014.fit(obs, sigma_px=-1.0)
