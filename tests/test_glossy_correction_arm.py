"""Arm (e) of experiments.glossy_correction measures what the correction adds (findings §9).

The arm runs the corrected calibration on noise-free detections plus i.i.d. noise and scores
it against the truth plus the same draws on the rows the loop kept. Told a bias that the
model predicts exactly (the model's own, matte rods), the two agree; told one with a
per-rod part the model cannot know, the arm shows the excess.
"""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd

from calib import synthetic
from calib.bias_correction import observation_bias
from calib.model import TABLE1, project
from calib.stereo import calibrate
from experiments import protocol
from experiments.glossy_correction import iid_corrected_arm
from tests.bias_reference import illuminations

SIGMA_PX = 0.15          # the sweep's random σ on glossy rods (reports/glossy_correction.md)


def _inputs(extra_px):
    ill = illuminations()["matte"]
    cams = {c.id: c for c in TABLE1}
    obs = synthetic.observe(TABLE1, protocol.calibration_points("wang2022"))
    c = obs.assign(u_true=obs["u"], b_nf=observation_bias(cams, obs, ill) + extra_px(len(obs)))
    P = synthetic.TABLE2_POINTS
    tpos = pd.DataFrame({"translation": np.arange(len(P)), "rod": 0, "X_w": P[:, 0],
                         "Y_w": P[:, 1]})
    tu = {}
    for cam in TABLE1:
        t = tpos.assign(camera=cam.id, u_true=project(cam, P[:, 0], P[:, 1]))
        tu[cam.id] = t.assign(b_nf=observation_bias(cams, t.assign(u=t["u_true"]), ill)
                              + extra_px(len(t)))
    exact = [tu[cam.id]["u_true"].to_numpy() for cam in TABLE1]
    return c, tu, exact, ill, P


FIT = functools.partial(calibrate, method="wang2022")


def _split(rows, arm, floor_arm, draws):
    # an arm's (X, Y) per draw and its floor's, (draws, 2) each
    got = [np.array([xy for a, xy in rows if a == k]) for k in (arm, floor_arm)]
    assert got[0].shape == got[1].shape == (draws, 2)
    return got


def _arm(extra_px, draws=4):
    c, tu, exact, ill, P = _inputs(extra_px)
    rows = list(iid_corrected_arm(c, tu, exact, SIGMA_PX, ill, FIT, None, P,
                                  np.random.default_rng(16), draws))
    return _split(rows, "iid_corrected", "iid_corrected_rows", draws)


def test_a_bias_the_model_predicts_costs_nothing():
    # the loop predicts the bias at its estimated cameras, the truth's differs by what
    # those cameras' error moves it (well below a per cent of the floor)
    e, floor = _arm(lambda n: np.zeros(n))
    np.testing.assert_allclose(e.mean(axis=0), floor.mean(axis=0), rtol=0.02)


def test_a_bias_the_model_does_not_know_shows():
    # a per-rod part of σ that no model predicts: (e) must rise clearly above its floor
    rng = np.random.default_rng(5)
    e, floor = _arm(lambda n: rng.normal(0.0, SIGMA_PX, n))
    assert e[:, 0].mean() > 1.15 * floor[:, 0].mean()


def _reference_arm(spread_px, draws=4):
    # arm (f) with a second reference that differs from the first by N(0, spread²) per rod
    from experiments.glossy_correction import reference_noise_arm
    c, tu, exact, _, P = _inputs(lambda n: np.zeros(n))
    rng = np.random.default_rng(9)
    c = c.assign(b_nf2=c["b_nf"] + rng.normal(0.0, 1.0, len(c)) * spread_px)
    tu = {k: t.assign(b_nf2=t["b_nf"] + rng.normal(0.0, 1.0, len(t)) * spread_px)
          for k, t in tu.items()}
    rows = list(reference_noise_arm(c, tu, exact, SIGMA_PX, FIT, P, np.random.default_rng(18),
                                    draws))
    return _split(rows, "ref_noise", "ref_noise_rows", draws)


def test_the_reference_arm_is_its_floor_for_two_equal_references():
    f, floor = _reference_arm(0.0)
    np.testing.assert_allclose(f, floor, rtol=1e-6)


def test_the_reference_arm_shows_two_references_that_differ():
    f, floor = _reference_arm(SIGMA_PX)
    assert f[:, 0].mean() > 1.15 * floor[:, 0].mean()
