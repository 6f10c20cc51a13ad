"""calib.parametrisation: k0 fixed and a u0 prior, against Eq. 14 as published."""

from pathlib import Path

import numpy as np
import pytest

from calib import load_model, save_model, synthetic
from calib.cli import main
from calib.errors import InputError, ModelFileError
from calib.model import TABLE1
from calib.parametrisation import (
    DEFAULT_U0_SIGMA_PX,
    Parametrisation,
    joint_reduced,
    of_model,
    parse,
)
from calib.refine import residual_jacobian
from calib.stereo import calibrate

DATA = Path(__file__).parent / "data"
CENTRE = (2048 - 1) / 2
PTS = synthetic.target_points(n_translations=7)


def _obs(cams, sigma=0.0, seed=0):
    return synthetic.observe(cams, PTS, sigma_px=sigma, rng=np.random.default_rng(seed))


def test_parse_names_and_errors():
    assert parse(None) == parse("eq14") == Parametrisation()
    assert parse("fix_k0").fixed() == {5: 0.0}
    assert parse("u0_prior").u0_sigma_px == DEFAULT_U0_SIGMA_PX
    p = parse("u0_prior:7.5")
    assert p.u0_sigma_px == 7.5 and p.label() == "u0_prior:7.5" and parse(p.label()) == p
    for bad in ("bogus", "fix_k0:3", "u0_prior:-1", "u0_prior:nan", "u0_prior:x", "", 3):
        with pytest.raises(InputError):
            parse(bad)


@pytest.mark.parametrize("name", ["fix_k0", "u0_prior:7", "centre"])
def test_reduced_jacobian_matches_finite_differences(name):
    par = parse(name)
    cam = TABLE1[1]
    X, Y = PTS["X_w"].to_numpy(float), PTS["Y_w"].to_numpy(float)
    u = synthetic.observe(TABLE1, PTS, 0.43, np.random.default_rng(1))
    u = u[u["camera"] == 2]["u"].to_numpy()
    red = par.reduced(cam.to_vector() + 1e-3, 2048, 0.43, cam.sign)

    def f(z):
        p = red.full(z)
        return red.residuals(p, residual_jacobian(p, cam.sign, X, Y, u, want_jac=False)[0])

    z = red.start()
    Jz = red.jacobian(residual_jacobian(red.full(z), cam.sign, X, Y, u)[1], z)
    assert Jz.shape == (X.size + len(par.priors(2048, 0.43)), z.size)
    step = 1e-6 * np.maximum(np.abs(z), 1e-2)
    for j in range(z.size):
        e = np.zeros_like(z)
        e[j] = step[j]
        fd = (f(z + e) - f(z - e)) / (2 * step[j])
        assert np.allclose(Jz[:, j], fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max()), j


@pytest.mark.parametrize("fixed_baseline", [False, True])
def test_joint_reduced_maps_both_cameras(fixed_baseline):
    n = 15 if fixed_baseline else 16
    kc = 12 if fixed_baseline else 13
    q = np.arange(1.0, n + 1)
    red = joint_reduced(parse("fix_k0"), q, fixed_baseline, 2048, (0.4, 0.5))
    assert red.template[5] == red.template[kc] == 0.0 and red.free.sum() == n - 2
    red = joint_reduced(parse("u0_prior:4"), q, fixed_baseline, 2048, (0.4, 0.5))
    r = red.residuals(q, np.zeros(0))
    assert np.allclose(r, [0.4 / 4 * (q[1] - CENTRE), 0.5 / 4 * (q[9] - CENTRE)])
    J = red.jacobian(np.zeros((0, n)))
    assert J[0, 1] == 0.4 / 4 and J[1, 9] == 0.5 / 4 and np.count_nonzero(J) == 2


def test_fix_k0_recovers_truth_with_k0_zero_exactly():
    truth = tuple(c.replace(k0=0.0) for c in TABLE1)
    model = calibrate(_obs(truth), parametrisation="fix_k0")
    for est, t, C in zip(model.cameras, truth, model.covariance):
        assert est.k0 == 0.0
        assert np.allclose(est.to_vector(), t.to_vector(), rtol=1e-10, atol=1e-10)
        assert np.all(C[5] == 0) and np.all(C[:, 5] == 0)
    assert of_model(model) == parse("fix_k0")
    assert max(model.rms_px) < 1e-9


def test_u0_prior_recovers_truth_at_sensor_centre_exactly():
    truth = tuple(c.replace(u0_px=CENTRE) for c in TABLE1)
    for sigma in (None, 0.43):       # σ estimated (≈ 0) or given: the prior sits at the truth
        model = calibrate(_obs(truth), sigma_px=sigma, parametrisation="u0_prior:5")
        for est, t in zip(model.cameras, truth):
            assert np.allclose(est.to_vector(), t.to_vector(), rtol=1e-10, atol=1e-9)
        assert of_model(model).u0_sigma_px == 5.0


def test_centre_round_trip_and_exact_recovery():
    """The centre replaces t without changing the camera; the optimum is Eq. 14's."""
    for cam in TABLE1:
        red = parse("centre").reduced(cam.to_vector(), 2048, 0.43, cam.sign)
        assert np.allclose(red.start()[3:5], cam.center_w_mm, rtol=1e-12)
        assert np.allclose(red.full(red.start()), cam.to_vector(), rtol=1e-12, atol=1e-12)
    model = calibrate(_obs(TABLE1), parametrisation="centre")
    for est, t in zip(model.cameras, TABLE1):
        assert np.allclose(est.to_vector(), t.to_vector(), rtol=1e-10, atol=1e-9)
    noisy = _obs(TABLE1, 0.43, 7)
    a, b = calibrate(noisy), calibrate(noisy, parametrisation="centre")
    for ca, cb in zip(a.cameras, b.cameras):      # same minimum, to the solver's tolerance
        assert np.allclose(ca.to_vector(), cb.to_vector(), rtol=1e-6, atol=1e-6)


def test_default_is_eq14_and_records_nothing():
    obs = _obs(TABLE1, 0.43, 2)
    m = calibrate(obs)
    assert m == calibrate(obs, parametrisation="eq14")
    assert "parametrisation" not in m.fit_info and of_model(m) == Parametrisation()


def test_u0_prior_is_in_the_joint_optimum_with_its_weight():
    """At the joint optimum ∂/∂u0 of the data + prior cost is 0 (not of the data alone)."""
    s, sp = 0.43, 5.0
    model = calibrate(_obs(TABLE1, s, 3), sigma_px=s, parametrisation=f"u0_prior:{sp}")
    for cam in model.cameras:
        X, Y, u = (_obs(TABLE1, s, 3).query(f"camera == {cam.id}")[c].to_numpy()
                   for c in ("X_w", "Y_w", "u"))
        r, J = residual_jacobian(cam.to_vector(), cam.sign, X, Y, u)
        g_data = J[:, 1] @ r
        g_prior = (s / sp) ** 2 * (cam.u0_px - CENTRE)
        assert g_prior != 0 and abs(g_data + g_prior) < 1e-4 * abs(g_prior)


def test_u0_prior_covariance_is_the_posterior():
    s, sp = 0.43, 5.0
    obs = _obs(TABLE1, s, 4)
    model = calibrate(obs, sigma_px=s, parametrisation=f"u0_prior:{sp}")
    cam = model.cameras[0]
    o = obs[obs["camera"] == 1]
    _, J = residual_jacobian(cam.to_vector(), 1, o["X_w"].to_numpy(), o["Y_w"].to_numpy(),
                             o["u"].to_numpy())
    A = J.T @ J / s**2
    A[1, 1] += 1 / sp**2
    assert np.allclose(model.covariance[0], np.linalg.inv(A), rtol=1e-6, atol=1e-14)
    assert np.sqrt(model.covariance[0][1, 1]) < sp


def test_fix_k0_and_prior_shrink_the_u0_spread():
    """Monte Carlo on a truth with k0 = 0 and u0 at the centre (no option is biased):
    predicted sd(u0) ≈ 30 px (Eq. 14), 2.3 px (fix_k0); 20 trials give sd to ±30 %, and the
    asserted ratios (3 and 1.5) sit far inside the predicted ones (13 and ~2.2 for σ = 10 px)."""
    truth = tuple(c.replace(k0=0.0, u0_px=CENTRE) for c in TABLE1)
    errs = {n: [] for n in ("eq14", "fix_k0", "u0_prior:10")}
    for t in range(20):
        obs = _obs(truth, 0.43, 100 + t)
        for n in errs:
            errs[n].append(calibrate(obs, sigma_px=0.43, parametrisation=n).cameras[0].u0_px)
    sd = {n: np.std(np.array(v) - CENTRE, ddof=1) for n, v in errs.items()}
    assert sd["eq14"] > 3 * sd["fix_k0"], sd
    assert sd["eq14"] > 1.5 * sd["u0_prior:10"], sd


def test_model_file_round_trip_and_old_files(tmp_path):
    model = calibrate(_obs(TABLE1, 0.43, 5), parametrisation="u0_prior:12")
    path = tmp_path / "m.json"
    save_model(model, path)
    back = load_model(path)
    assert back == model and of_model(back) == parse("u0_prior:12")
    old = calibrate(_obs(TABLE1, 0.43, 5))          # the default writes no entry: old layout
    save_model(old, tmp_path / "old.json")
    assert '"parametrisation"' not in (tmp_path / "old.json").read_text()
    assert of_model(load_model(tmp_path / "old.json")) == Parametrisation()
    text = path.read_text().replace('"u0_prior"', '"bogus"')
    (tmp_path / "bad.json").write_text(text)
    with pytest.raises(ModelFileError, match="parametrisation"):
        load_model(tmp_path / "bad.json")


def test_ma2014_takes_no_parametrisation():
    with pytest.raises(InputError, match="wang2022 only"):
        calibrate(_obs(TABLE1, 0.43, 6), method="ma2014", parametrisation="fix_k0")


def test_cli_parametrisation(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["calibrate", str(DATA / "hand_obs.csv"), "--out", str(out),
                 "--parametrisation", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("linescan calibrate: error: unknown parametrisation")
    assert err.count("\n") == 1 and not out.exists()
    assert main(["calibrate", str(DATA / "hand_obs.csv"), "--out", str(out),
                 "--parametrisation", "fix_k0"]) == 0
    assert "parametrisation: fix_k0" in capsys.readouterr().out
    m = load_model(out)
    assert of_model(m) == parse("fix_k0") and m.cameras[1].k0 == 0.0


def test_study_dry_run(tmp_path):
    """The experiment script end to end on 3 analytic trials (the report's layout)."""
    from experiments import parametrisation as study
    out = tmp_path / "p.md"
    assert study.main(["--trials", "3", "--out", str(out)]) == 0
    text = out.read_text()
    for name in study.OPTIONS:
        assert f"| analytic | {name} | 3 | 0 |" in text
    assert "analytic_noise-free" in text and "Parameter spread" in text
