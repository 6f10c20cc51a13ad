"""The correction leaves out the rods whose spot its own model flags (docs/findings.md §9).

On glossy rods a noisy detector keeps some spots that its noise-free run would flag (two
glints merged with a neighbour's): the model's bias there is that of the flagged spot, not
of what was detected (plastic at GGX alpha 0.2: -8.6 px predicted, -0.9 px detected). The
loop of :func:`calib.bias_correction.calibrate_corrected` fits without them, judged at the
current cameras at each pass; the detector's "wide" flag, which moves no centre, does not
count (findings §9: on glossy rods it flips with the cameras' last 0.1 px).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import calib.bias_correction as bc
from calib import synthetic
from calib.bias_correction import calibrate_corrected, observation_bias
from calib.image_plan import image_plan
from calib.lasers import illumination_from_rig
from calib.model import project
from calib.rig import load_rig
from calib.rod_bias import predict_images
from calib.stereo import calibrate
from experiments import protocol

GLOSSY = {"target.rod_surface": "plastic", "target.rod_roughness": 0.2}


@pytest.fixture(scope="module")
def case():
    rig = load_rig(overrides=GLOSSY)
    ill = illumination_from_rig(rig)
    cams = {c.id: c for c in rig.cameras}
    obs = synthetic.observe(rig.cameras, rig.target.positions())
    b, amb = observation_bias(cams, obs, ill, ambiguous=True)
    seen = np.isfinite(b)                  # rods with no spot (hidden) are not observed
    obs, b, amb = obs[seen].reset_index(drop=True), b[seen], amb[seen]
    # what the noisy detector returned on the flagged spots: not the model's bias (the
    # sweep's plastic 0.2 rod: -0.9 px detected, -8.6 px predicted)
    u = obs["u"].to_numpy() + np.where(amb, -0.9, b)
    return rig, ill, obs.assign(u=u), amb


def _test_error_mm(rig, model):
    P = protocol.TEST_POINTS_MM
    X, Y = model.measure(*(project(c, *P.T) for c in rig.cameras))
    return float(np.max(np.hypot(X - P[:, 0], Y - P[:, 1])))


def test_model_flags_some_rods_of_the_glossy_target(case):
    _, _, obs, amb = case
    assert 0 < amb.sum() < 0.15 * len(obs)


def test_a_spot_off_the_rod_is_flagged():
    """The sweep's steel rod at GGX alpha 0.2 (camera 1, image 6, rod 6): the model puts its
    spot 8.4 px off the axis, beyond the rod's apparent radius (5.2 px): a neighbour's."""
    rig = load_rig(overrides={"target.rod_surface": "metal", "target.rod_roughness": 0.2,
                              "target.rod_eta": [2.9] * 3, "target.rod_k": [3.0] * 3})
    ill = illumination_from_rig(rig)
    pos = rig.target.positions().query("translation == 6").assign(camera=1, u=0.0)
    b, amb = observation_bias({1: rig.camera(1)}, pos.reset_index(drop=True), ill,
                              ambiguous=True)
    assert b[6] < -8.0 and amb[6]
    assert not amb[np.isfinite(b) & (np.abs(b) < 2.5)].any()


def test_correction_leaves_them_out_and_recovers_the_truth(case):
    rig, ill, obs, amb = case
    fit = functools.partial(calibrate, method="wang2022")
    # tol_px 1e-5: the fixed point itself, not the default stop's ~1 um from it
    m = calibrate_corrected(obs, ill, fit, targets=rig.target.positions(), tol_px=1e-5,
                            max_iterations=20)
    info = m.fit_info["bias_correction"]
    assert info["converged"]
    assert info["n_left_out"] >= int(amb.sum())
    # the other rods carry the model's own bias: the loop lands on the true cameras
    assert _test_error_mm(rig, m) < 1e-3


def test_a_wide_spot_is_vouched_for():
    """The plastic rig at GGX alpha 0.2, at the true cameras: six spots whose FWHM at the
    top glint spans both glints are "wide" to the detector (over 1.6 x the image's
    median), which moves no centre; the loop keeps them (findings §9: the sweep's trial 5
    lost three such rods at the estimated cameras, 0.48 -> 0.86 mm of its X)."""
    rig = load_rig(overrides=GLOSSY)
    ill = illumination_from_rig(rig)
    cams = {c.id: c for c in rig.cameras}
    obs = synthetic.observe(rig.cameras, rig.target.positions())
    b, amb = observation_bias(cams, obs, ill, ambiguous=True)
    wide = np.zeros(len(obs), bool)
    bias = np.full(len(obs), np.nan)
    for cid, rows, X, Y, pos in image_plan(obs, None):
        res = predict_images(cams[cid], X, Y, np.zeros(len(X), int), ill)
        wide[rows], bias[rows] = res.ambiguous[pos], res.bias_px[pos]
    np.testing.assert_array_equal(b, bias)              # the same centres
    assert set(np.flatnonzero(wide & ~amb)) == {25, 26, 27, 40, 41, 87}
    assert not (amb & ~wide).any()


def _flags_at_passes(monkeypatch, row, passes):
    # observation_bias that also flags ``row`` at the given passes (1-based)
    real, calls = bc.observation_bias, []

    def fake(*args, **kwargs):
        b, amb = real(*args, **kwargs)
        calls.append(1)
        amb = amb.copy()
        amb[row] |= len(calls) in passes
        return b, amb

    monkeypatch.setattr(bc, "observation_bias", fake)
    return calls


def test_a_rod_flagged_only_at_the_uncorrected_cameras_comes_back(case, monkeypatch):
    """Judged at the current cameras: a flag raised only at the first pass (the
    uncorrected fit) does not cost the rod for good."""
    rig, ill, obs, amb = case
    row = int(np.flatnonzero(~amb)[0])
    fit = functools.partial(calibrate, method="wang2022")
    _flags_at_passes(monkeypatch, row, {1})
    m = calibrate_corrected(obs, ill, fit, targets=rig.target.positions())
    info = m.fit_info["bias_correction"]
    assert info["converged"] and info["n_left_out"] == int(amb.sum())


def test_a_rod_that_comes_back_and_is_flagged_again_stays_out(case, monkeypatch):
    """Out, back, out again: it stays out, and the loop stops (no oscillation)."""
    rig, ill, obs, amb = case
    row = int(np.flatnonzero(~amb)[0])
    fit = functools.partial(calibrate, method="wang2022")
    _flags_at_passes(monkeypatch, row, {1, 3, 5, 7, 9})
    m = calibrate_corrected(obs, ill, fit, targets=rig.target.positions())
    info = m.fit_info["bias_correction"]
    assert info["converged"] and info["n_left_out"] == int(amb.sum()) + 1
    assert info["iterations"] < bc.MAX_ITERATIONS


@pytest.mark.parametrize("method", ["wang2022", "ma2014"])
def test_the_public_call_leaves_them_out_as_the_loop_does(case, method):
    """``calibrate(correct_bias=True)`` refits the table less its left-out rows (its fast
    refit of the same table with ``u - b`` does not apply to them): the same model as the
    loop with a plain fit. A merge once made every such refit an InputError."""
    rig, ill, obs, _ = case
    got = calibrate(obs, method, correct_bias=True, rig=ill, targets=rig.target.positions())
    ref = calibrate_corrected(obs, ill, functools.partial(calibrate, method=method),
                              targets=rig.target.positions())
    assert got.fit_info["bias_correction"]["n_left_out"] > 0
    for a, b in zip(got.cameras, ref.cameras):
        np.testing.assert_allclose(a.to_vector(), b.to_vector(), rtol=1e-9, atol=1e-12)
