"""The placement prior's S estimated from the data (``placement_sigma_mm="auto"``,
calib.placement_prior).

Deterministic checks: the reduced REML criterion against the textbook one on a random
linear mixed model; the REML optimum is Helmert's/Förstner's fixed point with the prior
group's redundancy; the curvature and the Kackar–Harville gradient against differences;
the recorded redundancy against the joint Jacobian's hat matrix; the covariance term of
Ŝ's uncertainty is exactly rank one; an exact noise-free map gives S at the floor; the
input rules. The spread over seeds is in tests/test_placement_stats.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import calib
from calib import placement_fit, synthetic
from calib.errors import InputError
from calib.identifiability import joint_jacobian
from calib.placement_prior import (
    AUTO_FLOOR_MM,
    Linearised,
    check_sigma_or_auto,
    kackar_harville,
    reml_scatter,
)

CAMS = synthetic.table1_rig()


def _mixed(seed=0, n=60, na=4, nb=9, S_true=1.0):
    """A random linear model: rows J = [X | Z], pose priors N(0, (S / w0)²), data y."""
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(n, na + nb))
    J[:, na:] *= 0.3
    w0 = rng.uniform(0.5, 2.0, nb)
    b = rng.normal(size=nb) * S_true / w0
    y = J[:, :na] @ rng.normal(size=na) + J[:, na:] @ b + rng.normal(size=n)
    q = rng.normal(size=na + nb) * 0.1             # any linearisation point
    return J, y, q, np.arange(na, na + nb), w0


def _lin(J, y, q, pose, w0, S0=0.7):
    """:class:`Linearised` from the exact posterior at S0 (``q``: unused, any point)."""
    x, C = _posterior(J, y, pose, w0, S0)
    return Linearised(C[np.ix_(pose, pose)], x[pose], w0, S0)


def _brute_reml(J, y, pose, w0, S):
    """−2 log L_R of y = X β + Z b + e, b ~ N(0, diag((S / w0)²)), e ~ N(0, I)."""
    other = np.setdiff1d(np.arange(J.shape[1]), pose)
    X, Z = J[:, other], J[:, pose]
    V = np.eye(len(y)) + Z @ np.diag((S / w0) ** 2) @ Z.T
    Vi = np.linalg.inv(V)
    XVX = X.T @ Vi @ X
    P = Vi - Vi @ X @ np.linalg.solve(XVX, X.T @ Vi)
    return np.linalg.slogdet(V)[1] + np.linalg.slogdet(XVX)[1] + y @ P @ y


def _posterior(J, y, pose, w0, S):
    N = J.T @ J
    N[pose, pose] += (w0 / S) ** 2
    C = np.linalg.inv(N)
    return C @ (J.T @ y), C


def test_criterion_is_the_textbook_reml():
    """From the posterior at any S0, the same criterion as the textbook one."""
    J, y, q, pose, w0 = _mixed()
    S = np.array([0.05, 0.3, 1.0, 3.0])
    brute = np.array([_brute_reml(J, y, pose, w0, s) for s in S])
    for S0 in (0.1, 0.7, 5.0):
        ours = _lin(J, y, q, pose, w0, S0).criterion(np.log(S))
        np.testing.assert_allclose(ours - ours[0], brute - brute[0], rtol=1e-9, atol=1e-8)


def test_optimum_is_the_variance_component_fixed_point():
    """At Ŝ: Ŝ² = Σ (w0 b̂)² / r, r = Σ (1 − C_ii (w0 / Ŝ)²) (Helmert / Förstner)."""
    J, y, q, pose, w0 = _mixed(seed=3)
    lin = _lin(J, y, q, pose, w0)
    S, log_sd, bound = reml_scatter(lin)
    assert bound is None and 0.3 < S < 3.0
    x, C = _posterior(J, y, pose, w0, S)
    r = np.sum(1.0 - np.diag(C)[pose] * (w0 / S) ** 2)
    assert np.sum((w0 * x[pose]) ** 2) / r == pytest.approx(S * S, rel=1e-3)  # xatol 1e-4
    h = 1e-3
    f = lin.criterion(np.log(S) + np.array([-h, 0.0, h]))
    assert lin.curvature(math.log(S)) == pytest.approx((f[0] - 2 * f[1] + f[2]) / h ** 2,
                                                       rel=1e-4)
    assert log_sd == pytest.approx(math.sqrt(2.0 / lin.curvature(math.log(S))), rel=1e-12)


def test_kackar_harville_gradient_is_the_estimates_derivative():
    J, y, q, pose, w0 = _mixed(seed=4)
    S, h = 0.8, 1e-5
    x, C = _posterior(J, y, pose, w0, S)
    C2, g = kackar_harville(C, x, pose, w0 / S, 0.2)
    num = (_posterior(J, y, pose, w0, S * math.exp(h))[0]
           - _posterior(J, y, pose, w0, S * math.exp(-h))[0]) / (2 * h)
    np.testing.assert_allclose(g, num, rtol=1e-6, atol=1e-9 * np.abs(num).max())
    np.testing.assert_allclose(C2 - C, 0.04 * np.outer(g, g), rtol=1e-12, atol=1e-15)
    assert kackar_harville(C, x, pose, w0 / S, float("nan"))[0] is C     # at a bound


def _obs(sigma_px=0.05, seed=1, shift=0.0):
    pts = synthetic.target_points()
    rng = np.random.default_rng(seed + 100)
    t = pts["translation"].to_numpy()
    off = rng.normal(size=(t.max() + 1, 2)) * shift
    truth = pts.assign(X_w=pts["X_w"] + off[t, 0], Y_w=pts["Y_w"] + off[t, 1])
    o = synthetic.observe(CAMS, truth, sigma_px, np.random.default_rng(seed) if sigma_px else None)
    n = len(pts)
    return o.assign(X_w=np.tile(pts["X_w"].to_numpy(), len(o) // n),
                    Y_w=np.tile(pts["Y_w"].to_numpy(), len(o) // n))


@pytest.fixture(scope="module")
def placed_obs():
    return _obs(0.05, 2, shift=0.3)


def test_recorded_redundancy_is_the_hat_matrix_trace(placed_obs):
    for S in ("auto", 0.3):
        m = calib.calibrate(placed_obs, sigma_px=0.05, estimate_placement=True,
                            placement_sigma_mm=S)
        b = m.fit_info["placement"]
        J, _, n_data, _ = joint_jacobian(m, placed_obs)
        d = np.sqrt(np.einsum("ij,ij->j", J, J))
        Qm, _ = np.linalg.qr(J / d)
        h = np.einsum("ij,ij->i", Qm, Qm)[n_data:n_data + 21]
        assert b["prior_n"] == 21
        assert b["prior_redundancy"] == pytest.approx(np.sum(1.0 - h), rel=1e-6)
        assert b["prior_sigma_mode"] == ("auto" if S == "auto" else "stated")
    assert b["prior_sigma_mm"] == 0.3
    assert "prior_sigma_log_sd" not in b


def test_auto_records_its_estimate_and_adds_a_rank_one_term(placed_obs, monkeypatch):
    m = calib.calibrate(placed_obs, sigma_px=0.05, estimate_placement=True,
                        placement_sigma_mm="auto")
    b = m.fit_info["placement"]
    assert b["prior_sigma_bound"] is None and 0.0 < b["prior_sigma_log_sd"] < 1.0
    assert 0.05 < b["prior_sigma_mm"] < 2.0 and 5.0 < b["prior_redundancy"] < 21.0
    assert "placement scatter estimated from the data (REML): S = " in m.summary()
    monkeypatch.setattr(placement_fit, "kackar_harville", lambda C, *a: (C, None))
    plain = calib.calibrate(placed_obs, sigma_px=0.05, estimate_placement=True,
                            placement_sigma_mm="auto")
    assert plain.cameras == m.cameras                  # the same fit: only C differs
    # with σ given, auto's last pass is the fit a stated S = Ŝ gets, bit for bit (each
    # pass starts where a stated fit starts): the plug-in covariance
    stated = calib.calibrate(placed_obs, sigma_px=0.05, estimate_placement=True,
                             placement_sigma_mm=b["prior_sigma_mm"])
    assert stated.cameras == m.cameras
    np.testing.assert_array_equal(stated.covariance[0], plain.covariance[0])
    np.testing.assert_array_equal(stated.cross_covariance, plain.cross_covariance)
    full = np.block([[m.covariance[0], m.cross_covariance],
                     [m.cross_covariance.T, m.covariance[1]]])
    base = np.block([[plain.covariance[0], plain.cross_covariance],
                     [plain.cross_covariance.T, plain.covariance[1]]])
    dscale = np.sqrt(np.diag(base))
    ev = np.linalg.eigvalsh((full - base) / np.outer(dscale, dscale))
    assert ev[-1] > 0 and np.all(np.abs(ev[:-1]) < 1e-9 * ev[-1] + 1e-14)


def test_exact_noise_free_map_goes_to_the_floor():
    m = calib.calibrate(_obs(0.0), estimate_placement=True, placement_sigma_mm="auto")
    b = m.fit_info["placement"]
    assert b["prior_sigma_bound"] == "floor" and b["prior_sigma_log_sd"] is None
    assert b["prior_sigma_mm"] == pytest.approx(AUTO_FLOOR_MM, rel=1e-12)
    for c, t in zip(m.cameras, CAMS):
        np.testing.assert_allclose(c.to_vector(), t.to_vector(), rtol=1e-8, atol=1e-9)


def test_model_file_round_trips(placed_obs, tmp_path):
    m = calib.calibrate(placed_obs, estimate_placement=True, placement_sigma_mm="auto")
    calib.save_model(m, tmp_path / "m.json")
    assert calib.load_model(tmp_path / "m.json") == m


def test_input_rules(placed_obs):
    assert check_sigma_or_auto("auto") == "auto" and check_sigma_or_auto(" AUTO ") == "auto"
    assert check_sigma_or_auto("0.25") == 0.25
    for bad in ("automatic", "", 0.0, -1.0, float("inf"), None):
        with pytest.raises(InputError, match=r"placement_sigma_mm must be .*\(or 'auto'"):
            check_sigma_or_auto(bad)
    with pytest.raises(InputError, match="rod_sigma_mm must be a number"):
        calib.calibrate(placed_obs, estimate_placement=True, rod_sigma_mm="auto")
    with pytest.raises(InputError, match="only used with estimate_placement"):
        calib.calibrate(placed_obs, placement_sigma_mm="auto")
