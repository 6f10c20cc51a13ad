"""Under ``[tolerances]``: the sweeps' exact arm and reproduce's corrected-accuracy check.

- The sweeps' ``exact`` arm is told what the user measured (the trial's rig as known,
  :attr:`sim.as_built.AsBuilt.known`, the illumination ``rendered_data`` carries and
  ``calibrate --rig RENDER_DIR`` reads), never the nominal lasers; without tolerances
  that is the rig's own, as before.
- :mod:`experiments.corrected_accuracy`'s analytic reference draws its rigs from the same
  tolerances, and the random part pools the detection error ``u − u_true``; without
  tolerances both are bit for bit what they were.

Exact tests, and one seeded comparison of the check with and without the draw in its
reference (its margin is stated there).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from calib.lasers import illumination_from_rig
from calib.rig import load_rig
from experiments import config, protocol, seeds, sweep, trial
from experiments import corrected_accuracy as ca
from sim.as_built import draw

#: Tolerances that move the lasers (as built and as measured) and the target's placement.
LASERS = {"laser_position_mm": 5.0, "laser_measurement_mm": 1.0,
          "rod_diameter_measurement_mm": 0.007, "psf_measurement_px": 0.1}


def _point(overrides):
    return config.SweepPoint(0, "s", "p", 0.0, overrides, 7, 0.05)


def _spec():
    cols = sweep.result_columns(SimpleNamespace(sweeps=[{"param": "p"}]))
    return {"config": "t", "seed": 3, "data": "rendered", "spp": 1,
            "vary_render_seed": True, "columns": cols}


def _run_chunk_telling(monkeypatch, rig, point):
    """Run sweep.run_chunk on one trial, rendered_data standing in by analytic data with
    the same as-known illumination (rendered_data's default: illumination_from_rig of
    the trial's draw); returns what each corrected calibration was told."""
    import calib.stereo
    from experiments import rendered

    def fake_rendered(r, spp, seed, point, trial, **kw):
        return trial_data(r, seed, point, trial)

    def trial_data(r, seed, p, t):
        return trial.analytic_data(r.cameras, 0.05, seed, p, t, rig=r, illumination="known",
                                   placements=r.target.positions())

    told = []
    real = calib.stereo.calibrate

    def spy(obs, **kw):
        if kw.get("correct_bias"):
            told.append(kw["rig"])
        return real(obs, **kw)

    monkeypatch.setattr(rendered, "rendered_data", fake_rendered)
    monkeypatch.setattr(calib.stereo, "calibrate", spy)
    df = sweep.run_chunk(_spec(), point, [0])
    return df, told


@pytest.mark.slow    # ~10 s of CPU: six corrected calibrations
def test_the_sweeps_exact_arm_is_told_what_the_user_measured(monkeypatch):
    over = {"tolerances": LASERS}
    rig = load_rig(overrides=over)
    df, told = _run_chunk_telling(monkeypatch, rig, _point(over))
    ab = draw(rig, seeds.seed_sequence(3, 0, 0, "as_built"))
    known = illumination_from_rig(ab.known)
    assert known != illumination_from_rig(rig) and known != illumination_from_rig(ab.rig)
    assert told and all(t == known for t in told)
    ex = df[df["illumination"] == "exact"]
    assert len(ex) == len(protocol.METHODS) and (ex["status"] == "ok").all()


@pytest.mark.slow    # ~5 s of CPU: two stubbed rendered trials (truth, detection)
def test_rendered_data_carries_the_as_known_illumination(monkeypatch):
    """What the sweep's exact arm (and reproduce's corrected arm) is told: rendered_data's
    default illumination, the trial's rig as known (the renderer stubbed)."""
    import sim.render
    from experiments import rendered

    def fake_lines(r, positions, camera_id, spp=None, seed=None, **kw):
        n = positions["translation"].nunique() if isinstance(positions, pd.DataFrame) \
            else len(positions)
        return np.zeros((n, 2048))

    monkeypatch.setattr(sim.render, "render_lines", fake_lines)
    rig = load_rig(overrides={"tolerances": LASERS})
    d = rendered.rendered_data(rig, spp=1, seed=5, point=0, trial=0)
    ab = draw(rig, seeds.seed_sequence(5, 0, 0, "as_built"))
    assert d.illumination == illumination_from_rig(ab.known)
    err = ca.random_part_table(d)
    assert err is d.aux["detection_error"] and list(err.columns) == ["camera", "translation",
                                                                    "rod", "u"]
    d0 = rendered.rendered_data(load_rig(), spp=1, seed=5, point=0, trial=0)
    assert "detection_error" not in d0.aux                 # zero tolerances: as before
    assert ca.random_part_table(d0) is d0.obs["wang2022"]
    assert d0.illumination == illumination_from_rig(load_rig())


def test_zero_tolerances_leave_the_reference_bit_for_bit():
    rig = load_rig()
    pos = rig.target.positions()
    a = ca.analytic_reference(rig.cameras, pos, 0.05, seed=2, trials=3)
    b = ca.analytic_reference(rig.cameras, pos, 0.05, seed=2, trials=3, rig=rig)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    rows = a.assign(status="ok", method="wang2022", corrected=True)
    sigma = {"sigma_px": 0.05, "sigma_robust_px": np.nan, "dof": 100, "n_rods": 10,
             "n_trials": 3}
    r0 = ca.check(rows, rig.cameras, pos, sigma, seed=2, trials=3)
    r1 = ca.check(rows, rig.cameras, pos, sigma, seed=2, trials=3, rig=rig)
    assert r0 == r1 and "tolerances" not in r1
    assert not any("[tolerances]" in x for x in ca.lines(r1))


def test_the_reference_draws_each_trial_from_the_tolerances():
    from calib.stereo import calibrate
    from experiments import metrics

    rig = load_rig(overrides={"tolerances": {"map_placement_mm": 0.2}})
    pos = rig.target.positions()
    ref = ca.analytic_reference(rig.cameras, pos, 0.05, seed=2, trials=2, rig=rig)
    fixed = ca.analytic_reference(rig.cameras, pos, 0.05, seed=2, trials=2)
    assert not np.array_equal(ref["rms_x_mm"], fixed["rms_x_mm"])
    for t in range(2):          # each row is the scoring of that trial's drawn rig
        d = trial.analytic_data(rig.cameras, 0.05, 2, ca.POINT, t, placements=pos, rig=rig)
        m = calibrate(d.obs["wang2022"], method="wang2022", sigma_px=0.05)
        s = metrics.summarise(m, metrics.measure_points(m, *d.u_test_px, d.points_mm, 0.05),
                              rig.cameras)
        assert ref.loc[t, "rms_x_mm"] == s["rms_x_mm"] and ref.loc[t, "rms_y_mm"] == s["rms_y_mm"]


@pytest.mark.slow    # ~15 s of CPU: 70 analytic calibrations
def test_the_check_follows_the_draw_and_the_fixed_rig_reference_fails():
    """"Rendered" rows standing in by analytic trials of a rig with map_placement_mm 0.2
    (the budget's largest source: Table 2 X about 2.3 × the fixed rig's, reports/
    error_budget.md): against the reference drawn from the same tolerances the ratio is 1
    within the check's tolerance; against the old fixed-rig reference it is about 2, far
    outside it (a tolerance of ~0.2 at 10 trials). The seeds are the first tried; a correct
    check fails 4.55 % of them (tests/test_reproduce.py checks that rate)."""
    rig = load_rig(overrides={"tolerances": {"map_placement_mm": 0.2}})
    pos = rig.target.positions()
    rendered_like = ca.analytic_reference(rig.cameras, pos, 0.05, seed=7, trials=10, rig=rig)
    rows = rendered_like.assign(status="ok", method="wang2022", corrected=True)
    sigma = {"sigma_px": 0.05, "sigma_robust_px": np.nan, "dof": 10 ** 6, "n_rods": 112,
             "n_trials": 10}
    follows = ca.check(rows, rig.cameras, pos, sigma, seed=8, trials=30, rig=rig)
    assert follows["passed"], follows["axes"]
    assert follows["tolerances"] == ["map_placement_mm"]
    assert any("each rendered and each analytic trial draws" in x for x in ca.lines(follows))
    fixed = ca.check(rows, rig.cameras, pos, sigma, seed=8, trials=30)
    assert not fixed["passed"] and fixed["axes"]["X"]["ratio"] > 1.5, fixed["axes"]
