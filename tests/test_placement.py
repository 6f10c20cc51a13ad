"""The target's placement fitted with the cameras (issue 15: calib.placement, placement_fit).

Deterministic checks (exact to ~1e-9 where the arithmetic allows): the pose derivatives and
the joint Jacobian against central differences, noise-free recovery, the limit S → 0
(Wang's fit), the gauge as S → ∞, the cross-covariance in measure's σ, the model file,
the bias correction at the placed rods, the diagnostic. The spread over seeds is in
tests/test_placement_stats.py.
"""

from __future__ import annotations

import numpy as np
import pytest

import calib
from calib import synthetic
from calib.crossval import measurement_jacobian
from calib.errors import DegenerateDataError, InputError
from calib.identifiability import joint_jacobian
from calib.observations import validate_observations
from calib.placement import (
    layout_of,
    place_points,
    placed,
    placed_plan,
    pose_jacobian,
    rods_placed,
    summary_lines,
)
from calib.placement_fit import JointProblem

CAMS = synthetic.table1_rig()
P2 = synthetic.TABLE2_POINTS


def _obs(sigma_px=0.05, seed=1, shift=None):
    pts = synthetic.target_points()
    truth = pts if shift is None else shift(pts)
    o = synthetic.observe(CAMS, truth, sigma_px, np.random.default_rng(seed) if sigma_px else None)
    n = len(pts)
    return o.assign(X_w=np.tile(pts["X_w"].to_numpy(), len(o) // n),
                    Y_w=np.tile(pts["Y_w"].to_numpy(), len(o) // n))


def _pairs():
    return calib.model.project(CAMS[0], P2[:, 0], P2[:, 1]), \
        calib.model.project(CAMS[1], P2[:, 0], P2[:, 1])


@pytest.fixture(scope="module")
def obs():
    return _obs()


@pytest.fixture(scope="module")
def model(obs):
    return calib.calibrate(obs, estimate_placement=True, placement_sigma_mm=0.3)


def test_pose_jacobian_matches_central_differences():
    lay = layout_of(_obs(0.0))
    rng = np.random.default_rng(4)
    poses = rng.normal(0, [0.3, 0.3, 1e-3], (lay.n_translations, 3))
    rods = rng.normal(0, 0.05, (lay.n_rods, 2))
    D, R = pose_jacobian(lay, poses, 2, rods)
    h = np.array([1e-3, 1e-3, 1e-5])
    t = lay.row_translation(2)
    for j in range(3):
        num = np.zeros((len(t), 2))
        for sgn in (1, -1):
            p = poses.copy()
            p[:, j] += sgn * h[j]
            num += sgn * np.column_stack(placed(lay, p, 2, rods))
        num /= 2 * h[j]
        rows = np.arange(len(t))
        np.testing.assert_allclose(num, D[rows, :, j], rtol=1e-7, atol=1e-7)
    # ∂P/∂δ = R(ψ): a rod offset moves the rod by R δ
    d0 = np.column_stack(placed(lay, poses, 2, rods))
    moved = rods.copy()
    moved[:, 0] += 1e-3
    d1 = np.column_stack(placed(lay, poses, 2, moved))
    np.testing.assert_allclose((d1 - d0) / 1e-3, R[:, :, 0], rtol=1e-6, atol=1e-9)


def test_joint_jacobian_matches_central_differences(obs):
    per = validate_observations(obs)
    lay = layout_of(obs)
    prob = JointProblem(lay, per, (0.05, 0.07), 0.3, 0.02, 2048)
    rng = np.random.default_rng(2)
    q = np.concatenate([CAMS[0].to_vector(), CAMS[1].to_vector(),
                        rng.normal(0, [0.3, 0.3, 1e-3], (lay.n_translations, 3)).ravel(),
                        rng.normal(0, 0.02, 2 * lay.n_rods)])
    J = prob.jacobian(q)
    step = prob.scale() * 1e-5
    num = np.empty_like(J)
    for j in range(q.size):
        e = np.zeros(q.size)
        e[j] = step[j]
        num[:, j] = (prob.residuals(q + e) - prob.residuals(q - e)) / (2 * step[j])
    scale = np.abs(J).max(axis=0) + 1e-30
    assert np.max(np.abs(num - J) / scale) < 1e-6
    # the problem keeps the last point's evaluation (LM asks for J where it has just
    # evaluated r): after other points, and with that point changed in place, J is still
    # a fresh problem's, bit for bit
    fresh = JointProblem(lay, per, (0.05, 0.07), 0.3, 0.02, 2048)
    assert np.array_equal(prob.jacobian(q), fresh.jacobian(q.copy()))
    q2 = q + step
    prob.residuals(q2)
    q2[20] += 1e-3
    assert np.array_equal(prob.jacobian(q2), fresh.jacobian(q2.copy()))


@pytest.mark.parametrize("S", [0.5, None])        # the former default, stated; the default
def test_noise_free_data_are_recovered_exactly(S):
    m = calib.calibrate(_obs(0.0), estimate_placement=True, placement_sigma_mm=S)
    for c, t in zip(m.cameras, CAMS):    # tx to ~5e-9 of its size: the flat u0–θ–tx–k0 valley
        np.testing.assert_allclose(c.to_vector(), t.to_vector(), rtol=1e-8, atol=1e-9)
    # poses and points to ~1e-7 mm: with σ̂ ~ 1e-13 px the fit weighs rounding as noise,
    # which the near-gauge directions (condition ~1e13) amplify to that
    np.testing.assert_allclose(m.fit_info["placement"]["offset_mm"], 0.0, atol=5e-7)
    X, Y = m.measure(*_pairs())
    np.testing.assert_allclose(np.column_stack([X, Y]), P2, atol=5e-7)


def test_small_S_is_wang2022(obs):
    """S → 0 pins every pose to the map: Wang's fit, with the difference shrinking as S²."""
    w = calib.calibrate(obs, sigma_px=0.05)
    Xw, Yw = w.measure(*_pairs())
    diffs = []
    for S in (1e-4, 1e-5, 1e-6):
        m = calib.calibrate(obs, sigma_px=0.05, estimate_placement=True, placement_sigma_mm=S)
        X, Y = m.measure(*_pairs())
        diffs.append(max(np.max(np.abs(X - Xw)), np.max(np.abs(Y - Yw))))
    assert diffs[2] < 1e-9                   # mm: Wang's measurement, to rounding
    assert 50 < diffs[0] / diffs[1] < 200    # the difference goes as S² (1.6e-6, 1.6e-8 mm)
    m = calib.calibrate(obs, sigma_px=0.05, estimate_placement=True, placement_sigma_mm=1e-6)
    for C, Cw in zip(m.covariance, w.covariance):
        np.testing.assert_allclose(C, Cw, rtol=1e-3, atol=1e-12 * np.abs(Cw).max())
    assert np.abs(m.cross_covariance).max() < 1e-3 * np.abs(m.covariance[0]).max()


def _joint_point_covariance(model, obs, pts):
    """Covariance (2K, 2K) of K measured points (exact pairs), from the joint fit's full
    covariance (cameras and poses), mm²."""
    J, _, _, _ = joint_jacobian(model, obs)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    C16 = ((Vt.T / s**2) @ Vt)[:16, :16]
    u1, u2 = (calib.model.project(c, pts[:, 0], pts[:, 1]) for c in CAMS)
    G = measurement_jacobian(model, *model.measure(u1, u2)).reshape(2 * len(pts), 16)
    return G @ C16 @ G.T


def test_large_S_leaves_the_gauge_to_the_prior(obs):
    """S → ∞: the pixels still fit, but the frame (a common shift and rotation of every
    placement and of the cameras) is fixed by the prior alone: a measured point's σ grows
    in proportion to S, while the distance between two points of one row stays as the
    rigid target's spacing fixes it."""
    pts = np.array([[-300.0, 0.0], [300.0, 0.0]])
    sd_point, sd_dist = {}, {}
    for S in (1.0, 10.0, 100.0):
        m = calib.calibrate(obs, sigma_px=0.05, estimate_placement=True, placement_sigma_mm=S)
        assert max(m.rms_px) < 0.04                           # the pixels fit as well
        C = _joint_point_covariance(m, obs, pts)
        sd_point[S] = np.sqrt(C[1, 1])                        # Y of the first point
        g = np.array([-1.0, 0.0, 1.0, 0.0])                   # X2 − X1
        sd_dist[S] = np.sqrt(g @ C @ g)
    assert 9.5 < sd_point[100.0] / sd_point[10.0] < 10.5      # 3.82 → 37.8 mm
    assert abs(sd_dist[10.0] / sd_dist[1.0] - 1) < 0.02       # 0.0518 → 0.0520 mm


def test_measure_sigma_includes_the_cross_covariance(model):
    """measure's σ = the joint (16 x 16) covariance propagated through Eq. 16."""
    u1, u2 = _pairs()
    S = model.point_covariance(u1, u2, sigma_px=0.0)
    G = measurement_jacobian(model, *model.measure(u1, u2))
    C = np.block([[model.covariance[0], model.cross_covariance],
                  [model.cross_covariance.T, model.covariance[1]]])
    np.testing.assert_allclose(S, G @ C @ np.swapaxes(G, 1, 2), rtol=1e-9,
                               atol=1e-12 * np.abs(S).max())
    no_cross = calib.StereoModel(model.method, model.cameras, model.lens_coeffs,
                                 model.covariance, model.sigma_px)
    assert not np.allclose(no_cross.point_covariance(u1, u2, sigma_px=0.0), S, rtol=1e-3)


def test_model_file_round_trips(model, tmp_path):
    p = tmp_path / "m.json"
    calib.save_model(model, p)
    back = calib.load_model(p)
    assert back == model
    assert back.fit_info["placement"]["offset_mm"] == model.fit_info["placement"]["offset_mm"]
    np.testing.assert_array_equal(back.cross_covariance, model.cross_covariance)
    assert "cross_covariance" not in p.read_text() or back.method == "wang2022p"


def test_same_as_method_name(obs):
    a = calib.calibrate(obs, estimate_placement=True)
    b = calib.calibrate(obs, method="wang2022p")
    assert a == b and a.method == "wang2022p"
    c = calib.calibrate(obs, method="wang2022p", placement_sigma_mm="auto")
    assert c == a and a.fit_info["placement"]["prior_sigma_mode"] == "auto"   # the default
    d = calib.calibrate(obs, method="wang2022p", placement_sigma_mm=0.5)
    assert d.fit_info["placement"]["prior_sigma_mode"] == "stated" and d != a


def test_refusals(obs):
    with pytest.raises(InputError, match="no rigid target"):
        calib.calibrate(obs, method="ma2014", estimate_placement=True)
    with pytest.raises(InputError, match="translation"):
        calib.calibrate(obs.drop(columns="translation"), estimate_placement=True)
    with pytest.raises(DegenerateDataError, match="translation 2 has 1 rod"):
        calib.calibrate(obs[~((obs["translation"] == 2) & (obs["rod"] > 0))],
                        estimate_placement=True)
    for bad in (0.0, -1.0, float("nan"), "x"):
        with pytest.raises(InputError, match="placement_sigma_mm"):
            calib.calibrate(obs, estimate_placement=True, placement_sigma_mm=bad)
    with pytest.raises(InputError, match="only used with estimate_placement"):
        calib.calibrate(obs, placement_sigma_mm=0.3)


@pytest.mark.parametrize("S", [0.3, None])        # stated; the default, auto (Ŝ ≈ 0.27 mm)
def test_recovers_a_known_placement_error_and_flags_it(S):
    """One translation 1.2 mm off (4 S): the fit finds it and the diagnostic flags it; with S
    estimated, the blunder raises Ŝ but still stands beyond 3 Ŝ."""
    def shift(pts):
        m = pts["translation"] == 4
        return pts.assign(X_w=pts["X_w"] + 1.2 * m)
    o = _obs(0.05, 3, shift)
    m = calib.calibrate(o, sigma_px=0.05, estimate_placement=True, placement_sigma_mm=S)
    b = m.fit_info["placement"]
    d = np.asarray(b["offset_mm"])
    rel = d - d.mean(axis=0)                   # the frame's own offset is the prior's
    assert abs(rel[4, 0] - 1.2 * 6 / 7) < 0.1
    text = "\n".join(summary_lines(b))
    flagged = [ln for ln in text.splitlines() if "<- beyond 3 x" in ln]
    assert len(flagged) == 1 and flagged[0].startswith("  translation 4 sits")
    assert "translation 4 sits" in m.summary()


def test_placed_plan_moves_the_rods(model, obs):
    from calib.image_plan import image_plan
    b = model.fit_info["placement"]
    plan = image_plan(obs)
    moved = placed_plan(plan, obs["translation"], b)
    for (_, rows, X, Y, _), (_, _, Xp, Yp, _) in zip(plan, moved):
        t = np.full(len(X), obs["translation"].to_numpy()[rows[0]])
        np.testing.assert_array_equal(np.column_stack(place_points(b, t, X, Y)),
                                      np.column_stack([Xp, Yp]))
    lay = layout_of(obs)
    poses = np.column_stack([np.asarray(b["offset_mm"]), np.radians(b["rotation_deg"])])
    P = rods_placed(lay, poses)
    Q = np.column_stack(place_points(b, lay.translations[lay.rod_translation],
                                     lay.rod_xy_mm[:, 0], lay.rod_xy_mm[:, 1]))
    np.testing.assert_allclose(P, Q, atol=1e-12)


def test_identifiability_shows_the_new_directions(model, obs):
    from calib.identifiability import identifiability_report
    text = identifiability_report(model, obs).text()
    assert "21 pose parameters, 7 translations" in text
    assert "fixed mostly by the map's prior" in text
    J, names, n_data, _ = joint_jacobian(model, obs)
    assert J.shape == (n_data + 21, 16 + 21) and names[16] == "t0.dx_mm"


def test_crossval_runs_with_placement(obs):
    from calib.crossval import crossval
    res = crossval(obs, sigma_px=0.05, estimate_placement=True, placement_sigma_mm=0.3)
    assert res.models[0].method == "wang2022p" and np.isfinite(res.chi2)


@pytest.mark.parametrize("S", [0.5, None])        # the former default, stated; the default
def test_correct_bias_with_placement(obs, S):
    from calib.lasers import read_illumination
    ill = read_illumination("scenes/default.toml")
    m = calib.calibrate(obs, sigma_px=0.05, estimate_placement=True, correct_bias=True, rig=ill,
                        targets=synthetic.target_points(), placement_sigma_mm=S)
    assert m.method == "wang2022p" and "placement" in m.fit_info
    assert m.fit_info["bias_correction"]["iterations"] >= 1


def test_placement_errors_are_a_rigid_motion_per_translation():
    """The experiments' placement errors are the rig's [tolerances] map_placement_mm and
    map_placement_rot_deg (sim.as_built): each translation moves rigidly, and the trial's
    true offsets (aux["placement_true"]) are its rods' mean displacement."""
    from experiments import protocol, trial
    d = trial.analytic_data(protocol.DEFAULT_CAMERAS, 0.0, 3, 0, 0, placement_mm=0.3,
                            placement_rot_deg=0.05)
    off = d.aux["placement_true"]["wang2022"]
    assert len(off) == 7 and d.placement_sigma_mm == 0.3 and np.all(off[["dx_mm", "dy_mm"]] != 0)
    from calib.rig import load_rig
    from sim.as_built import draw
    rig = load_rig(overrides={"tolerances": {"map_placement_mm": 0.3,
                                             "map_placement_rot_deg": 0.05}})
    t = synthetic.target_points()
    built = draw(rig, np.random.SeedSequence(0)).place(t)
    for tr, g in built.groupby("translation"):
        a = t[t["translation"] == tr][["X_w", "Y_w"]].to_numpy()
        b = g[["X_w", "Y_w"]].to_numpy()
        np.testing.assert_allclose(np.linalg.norm(np.diff(b, axis=0), axis=1),
                                   np.linalg.norm(np.diff(a, axis=0), axis=1), rtol=1e-12)
        assert np.abs(b - a).max() > 0


def test_rod_offsets_with_the_targets_precision(tmp_path):
    """--rod-sigma-mm: every rod's offset on the target is fitted too; a rod 0.4 mm off its
    drawing (8 σ_rod) stands out of its translation's estimates (shrunk by the tight prior:
    the sight lines run near X there), and the model round-trips."""
    def warp(pts):
        m = ((pts["translation"] == 2) & (pts["rod"] == 3)).to_numpy()
        return pts.assign(X_w=pts["X_w"] + 0.4 * m)
    o = _obs(0.05, 5, warp)
    m = calib.calibrate(o, sigma_px=0.05, estimate_placement=True, placement_sigma_mm=0.3,
                        rod_sigma_mm=0.05)
    b = m.fit_info["placement"]
    d = np.asarray(b["rod_offset_mm"])
    assert d.shape == (56, 2) and len(b["rod_offset_sigma_mm"]) == 56
    t = np.asarray(b["rod_translation"])
    mine = np.flatnonzero(t == 2)
    k = mine[np.argmax(np.abs(d[mine, 0]))]
    others = np.delete(d[mine, 0], np.flatnonzero(mine == k))
    assert b["rod_xy_mm"][k][0] == -500.0 + 3 * 100.0
    assert d[k, 0] > 3 * np.sqrt(np.mean(others ** 2)), (d[k, 0], others)
    calib.save_model(m, tmp_path / "m.json")
    assert calib.load_model(tmp_path / "m.json") == m
