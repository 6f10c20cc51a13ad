"""The Heikkilä loop (calib.bias_correction) in calibration, measurement, model file and CLI.

Synthetic data with the model's own bias (observations = axis projection + predicted
bias, from the true cameras): the corrected calibration must recover the truth that the
uncorrected one misses, in a few iterations.
"""

from __future__ import annotations

import json
import re
import tomllib

import numpy as np
import pandas as pd
import pytest

from calib import load_model, save_model, synthetic
from calib.bias_correction import (
    MAX_ITERATIONS,
    bias_camera,
    calibrate_corrected,
    illumination_from_model,
    measure_corrected,
    observation_bias,
)
from calib.cli import main
from calib.errors import InputError
from calib.lasers import read_illumination
from calib.model import TABLE1, project
from calib.stereo import calibrate
from experiments import protocol

TRUE = {1: TABLE1[0], 2: TABLE1[1]}
RIG = "scenes/default.toml"


@pytest.fixture(scope="module")
def ill():
    return read_illumination(RIG)


def biased_observations(method, ill):
    obs = synthetic.observe(TABLE1, protocol.calibration_points(method))
    return obs.assign(u=obs["u"] + observation_bias(TRUE, obs, ill))


def biased_pairs(ill):
    P = protocol.TEST_POINTS_MM
    single = pd.DataFrame({"camera": np.repeat([1, 2], len(P)), "X_w": np.tile(P[:, 0], 2),
                           "Y_w": np.tile(P[:, 1], 2), "u": 0.0})
    b = observation_bias(TRUE, single, ill)
    return P, project(TABLE1[0], *P.T) + b[:len(P)], project(TABLE1[1], *P.T) + b[len(P):]


@pytest.fixture(scope="module")
def wang(ill):
    obs = biased_observations("wang2022", ill)
    return obs, calibrate(obs), calibrate(obs, correct_bias=True, rig=ill)


def test_corrected_calibration_recovers_the_truth_from_the_flat_valley(wang):
    _, plain, fixed = wang
    info = fixed.fit_info["bias_correction"]
    assert info["converged"] and 1 <= info["iterations"] <= 5
    assert info["last_change_px"] < 1e-3
    for c0, c, t in zip(plain.cameras, fixed.cameras, TABLE1):
        assert abs(c0.u0_px - t.u0_px) > 100          # the uncorrected fit slid along Eq. 14
        assert abs(c.u0_px - t.u0_px) < 0.1
        assert abs(c.theta_deg - t.theta_deg) < 1e-3
        assert abs(c.tx_mm - t.tx_mm) < 0.1


def test_corrected_measurement(wang, ill):
    _, plain, fixed = wang
    P, u1, u2 = biased_pairs(ill)
    X0, Y0 = plain.measure(u1, u2)
    X, Y, n_iter = measure_corrected(fixed, u1, u2)
    assert 1 <= n_iter <= 5
    err0 = np.hypot(X0 - P[:, 0], Y0 - P[:, 1])
    err = np.hypot(X - P[:, 0], Y - P[:, 1])
    assert np.sqrt(np.mean(err0**2)) > 0.5
    assert np.max(err) < 0.01


def test_many_pairs_read_the_bias_from_a_table(wang, ill):
    """Above ``table_above`` pairs the lone-rod bias comes from a LoneTable: the same
    points as the per-pair model to what its interpolation (<~0.002 px) moves them."""
    _, _, fixed = wang
    rng = np.random.default_rng(5)
    P = np.column_stack([rng.uniform(-500, 500, 40), rng.uniform(-400, 400, 40)])
    single = pd.DataFrame({"camera": np.repeat([1, 2], len(P)), "X_w": np.tile(P[:, 0], 2),
                           "Y_w": np.tile(P[:, 1], 2), "u": 0.0})
    b = observation_bias(TRUE, single, ill)
    u1, u2 = project(TABLE1[0], *P.T) + b[:len(P)], project(TABLE1[1], *P.T) + b[len(P):]
    Xe, Ye, _ = measure_corrected(fixed, u1, u2)                      # 40 pairs: the model
    Xt, Yt, n = measure_corrected(fixed, u1, u2, table_above=10)      # the table
    assert 1 <= n <= 5
    d = np.hypot(Xt - Xe, Yt - Ye)
    assert 0 < d.max() < 0.01, d.max()          # mm; measured ~0.002
    assert np.hypot(Xt - P[:, 0], Yt - P[:, 1]).max() < 0.02


def test_ma2014_loop_converges_and_helps(ill):
    obs = biased_observations("ma2014", ill)
    clean = calibrate(synthetic.observe(TABLE1, protocol.calibration_points("ma2014")),
                      "ma2014")
    plain = calibrate(obs, "ma2014")
    fixed = calibrate(obs, "ma2014", correct_bias=True, rig=ill)
    info = fixed.fit_info["bias_correction"]
    assert fixed.method == "ma2014" and info["converged"] and info["iterations"] <= 5
    # the corrected fit is the bias-free fit, up to the bias model seen through ma2014's
    # own (slightly wrong) cameras
    d_plain = max(abs(a.u0_px - b.u0_px) for a, b in zip(plain.cameras, clean.cameras))
    d_fixed = max(abs(a.u0_px - b.u0_px) for a, b in zip(fixed.cameras, clean.cameras))
    assert d_fixed < 0.5 * d_plain
    cam = bias_camera(fixed, 1)
    assert (cam.k0, cam.k1) == (fixed.lens_coeffs[0][2], fixed.lens_coeffs[0][3])


def test_loop_stops_at_max_iterations(ill):
    obs = biased_observations("wang2022", ill)
    m = calibrate_corrected(obs, ill, calibrate, max_iterations=1)
    info = m.fit_info["bias_correction"]
    assert info["iterations"] == 1 and not info["converged"]
    assert MAX_ITERATIONS >= 5


def test_targets_supply_rods_missing_from_the_observations(ill):
    pos = protocol.calibration_points("wang2022")
    obs = synthetic.observe(TABLE1, pos)
    full = observation_bias(TRUE, obs, ill)
    keep = ~((obs["translation"] == 0) & (obs["rod"] == 3))
    with_t = observation_bias(TRUE, obs[keep].reset_index(drop=True), ill, targets=pos)
    without = observation_bias(TRUE, obs[keep].reset_index(drop=True), ill)
    np.testing.assert_array_equal(with_t, full[keep.to_numpy()])
    assert np.max(np.abs(without - full[keep.to_numpy()])) > 1e-3   # rod 3 shaded others


def test_model_file_keeps_what_the_correction_used(wang, ill, tmp_path):
    _, _, fixed = wang
    save_model(fixed, tmp_path / "m.json")
    back = load_model(tmp_path / "m.json")
    assert back == fixed
    assert illumination_from_model(back) == ill
    assert illumination_from_model(calibrate(wang[0])) is None


def test_api_needs_the_lasers(wang):
    with pytest.raises(InputError, match="needs the lasers"):
        calibrate(wang[0], correct_bias=True)


# -- CLI -----------------------------------------------------------------------------------
@pytest.fixture
def files(tmp_path, wang, ill):
    obs, _, _ = wang
    obs_csv = tmp_path / "obs.csv"
    obs.to_csv(obs_csv, index=False, float_format="%.17g")
    P, u1, u2 = biased_pairs(ill)
    pairs = tmp_path / "pairs.csv"
    pd.DataFrame({"u1": u1, "u2": u2}).to_csv(pairs, index=False, float_format="%.17g")
    return tmp_path, obs_csv, pairs, P


def test_cli_calibrate_and_measure_with_correction(files, capsys):
    d, obs_csv, pairs, P = files
    model = d / "model.json"
    assert main(["calibrate", str(obs_csv), "--correct-bias", "--rig", RIG,
                 "--out", str(model)]) == 0
    doc = json.loads(model.read_text())
    block = doc["fit_info"]["bias_correction"]
    assert block["illumination"]["rod_diameter_mm"] == 10.0
    assert len(block["illumination"]["lasers"]) == 2 and block["converged"]
    out = d / "points.csv"
    assert main(["measure", str(model), str(pairs), "--correct-bias", "--out", str(out),
                 "--sigma-px", "0"]) == 0
    got = pd.read_csv(out)
    assert np.max(np.hypot(got["X_w"] - P[:, 0], got["Y_w"] - P[:, 1])) < 0.01


def _rig_file(d, change):
    with open(RIG, "rb") as f:
        rig = tomllib.load(f)
    change(rig)
    path = d / "rig.json"
    path.write_text(json.dumps(rig))
    return path


@pytest.mark.parametrize("change, args, match", [
    (None, [], "needs the lasers"),
    (lambda r: r["lasers"][0].update(positon_mm=[0.0, 0.0, 0.0]), None,
     "unknown key 'lasers\\[1\\].positon_mm'"),
    (lambda r: r["target"].update(rod_diameter_mm=1000.0), None, "must be < spacing_mm"),
    (lambda r: r["lasers"][1].update(position_mm=[1275.0, -515.0, -80.0]), None,
     "behind the plate"),
    (lambda r: r["target"].update(rod_diameter_mm=0.0), None, "rod_diameter_mm must be > 0"),
    (lambda r: r["target"].update(rod_diameter_mm=-10.0), None, "rod_diameter_mm must be > 0"),
])
def test_cli_bad_rig_is_one_line_exit_2_nothing_written(files, capsys, change, args, match):
    d, obs_csv, _, _ = files
    if args is None:
        args = ["--rig", str(_rig_file(d, change))]
    model = d / "model.json"
    assert main(["calibrate", str(obs_csv), "--correct-bias", *args,
                 "--out", str(model)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert re.search(match, err), err
    assert not model.exists()


def test_cli_measure_correct_bias_needs_a_corrected_model(files, capsys):
    d, obs_csv, pairs, _ = files
    model = d / "plain.json"
    assert main(["calibrate", str(obs_csv), "--out", str(model)]) == 0
    out = d / "points.csv"
    assert main(["measure", str(model), str(pairs), "--correct-bias", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "no bias-correction block" in err[-1] and len(err) >= 1
    assert not out.exists()


def test_loop_convergence_is_printed_and_kept_in_the_summary(wang, ill, tmp_path):
    from calib.bias_correction import calibrate_corrected
    from calib.modelfile import load_model, save_model
    obs, _, corrected = wang
    block = corrected.fit_info["bias_correction"]
    line = next(x for x in corrected.summary().splitlines() if x.startswith("bias correction"))
    assert f"converged in {block['iterations']} iteration" in line and "NOT" not in line
    save_model(corrected, tmp_path / "m.json")
    assert line in load_model(tmp_path / "m.json").summary()
    short = calibrate_corrected(obs, ill, calibrate, max_iterations=1)
    assert not short.fit_info["bias_correction"]["converged"]
    assert "bias correction: NOT converged after 1 iterations" in short.summary()


def test_cli_prints_the_loop_state(files, capsys):
    d, obs_csv, _, _ = files
    assert main(["calibrate", str(obs_csv), "--correct-bias", "--rig", RIG,
                 "--out", str(d / "m.json")]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^bias correction: converged in \d+ iterations? "
                     r"\((last change|next change predicted)", out, re.M)


def _blinded(res, X_w):
    # an ImageBias with no spot for the rods at X_w > 0 (an unpredictable bias)
    return res._replace(bias_px=np.where(np.asarray(X_w, float) > 0, np.nan, res.bias_px))


def _blind_right(real):
    """predict_image or predict_images (the rods come first in both) that finds no spot for
    a rod at X_w > 0."""
    return lambda cam, X_w, Y_w, *a, **k: _blinded(real(cam, X_w, Y_w, *a, **k), X_w)


def test_per_pair_path_is_a_lone_rod_call_per_pair(wang, ill):
    """measure_corrected's model path predicts all pairs of an iteration in one
    predict_images call per camera, each pair an image of its own: the same bits as the
    lone-rod predict_image call per pair it replaced, found spots and none alike."""
    from calib.bias_correction import bias_camera
    from calib.rod_bias import predict_image, predict_images
    _, _, fixed = wang
    rng = np.random.default_rng(8)
    X = np.r_[rng.uniform(-500, 500, 30), 1300.0]       # the last: off camera 2's sensor
    Y = np.r_[rng.uniform(-400, 400, 30), 0.0]
    for k in (1, 2):
        cam = bias_camera(fixed, k)
        one = np.array([predict_image(cam, [x], [y], ill).bias_px[0] for x, y in zip(X, Y)])
        all_ = predict_images(cam, X, Y, np.arange(X.size), ill).bias_px
        assert one.tobytes() == all_.tobytes()
    assert np.isnan(one[-1]) and np.isfinite(one[:-1]).all()


@pytest.mark.parametrize("table_above", [256, 10])
def test_unpredicted_bias_is_flagged(wang, ill, monkeypatch, table_above):
    """A bias the model cannot predict is left at 0 and reported, per pair and via the
    table, never silently."""
    import calib.bias_correction as bc
    import calib.layout_bias as lb
    _, _, fixed = wang
    P, u1, u2 = biased_pairs(ill)
    X0, Y0, _ = measure_corrected(fixed, u1, u2, table_above=table_above)
    monkeypatch.setattr(bc, "predict_images", _blind_right(bc.predict_images))
    monkeypatch.setattr(lb, "predict_images", _blind_right(lb.predict_images))
    X, Y, _, un = measure_corrected(fixed, u1, u2, table_above=table_above,
                                    return_unpredicted=True)
    assert un.dtype == bool and un.shape == X.shape
    clear = np.abs(X) > 1.0                 # points on X_w = 0 may fall either side
    if table_above > len(u1):               # per pair: exactly the rods at X_w > 0
        np.testing.assert_array_equal(un[clear], X[clear] > 0)
        left = ~un & clear
        # the others are corrected as before, to the loop's tolerance (it may stop earlier)
        np.testing.assert_allclose(X[left], X0[left], rtol=0, atol=1e-3)
    else:                                   # table: any point leaning on a blind node
        assert un[X > 50].all() and not un[X < -50].any()


def test_cli_measure_counts_unpredicted_bias(files, capsys, monkeypatch):
    import calib.bias_correction as bc
    import calib.layout_bias as lb
    d, obs_csv, pairs, P = files
    model = d / "model.json"
    assert main(["calibrate", str(obs_csv), "--correct-bias", "--rig", RIG,
                 "--out", str(model)]) == 0
    capsys.readouterr()
    monkeypatch.setattr(bc, "predict_images", _blind_right(bc.predict_images))
    monkeypatch.setattr(lb, "predict_images", _blind_right(lb.predict_images))
    out = d / "points.csv"
    assert main(["measure", str(model), str(pairs), "--correct-bias", "--out", str(out)]) == 0
    got = pd.read_csv(out)
    flag = got["bias_unpredicted"].to_numpy()
    n = int(flag.sum())
    clear = np.abs(got["X_w"]) > 1.0        # points on X_w = 0 may fall either side
    assert 0 < n < len(got) and set(flag) == {0, 1}
    np.testing.assert_array_equal(flag[clear], got["X_w"][clear] > 0)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"note: {n} of {len(got)} pairs: bias not "
                                               "predictable"), err
