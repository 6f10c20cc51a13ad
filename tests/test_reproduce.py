"""``linescan reproduce`` on analytic observations and one trial's scoring."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from calib.model import project
from experiments import metrics, protocol, reproduce, tables, trial


@pytest.fixture(scope="module")
def analytic_reports(tmp_path_factory):
    out = tmp_path_factory.mktemp("reports")
    result = reproduce.run(out, data="analytic", trials=5, seed=5, progress=False)
    return out, result


def test_writes_tables_with_the_right_columns(analytic_reports):
    out, result = analytic_reports
    for name in ("table1.md", "table1.csv", "table1.tex", "table2.md", "table2.csv",
                 "table2.tex", "error_map.png", "trials.csv", "reproduce.json"):
        assert (out / name).is_file(), name
    t2 = pd.read_csv(out / "table2.csv")
    assert tuple(t2.columns) == (*metrics.TABLE2_COLUMNS, "corrected")
    assert sorted(set(t2["method"])) == sorted(protocol.METHODS)
    assert not t2["corrected"].any()          # analytic data: no bias, no corrected arm
    assert len(t2) == 21 * len(protocol.METHODS) and sorted(set(t2["point"])) == list(range(1, 22))
    np.testing.assert_allclose(t2["dX"], t2["X_meas"] - t2["X_true"], atol=1e-9)
    np.testing.assert_allclose(t2[["X_true", "Y_true"]].to_numpy()[:21],
                               protocol.TEST_POINTS_MM, atol=0)
    t1 = pd.read_csv(out / "table1.csv")
    assert {"camera", "parameter", "method", "estimate", "sigma", "true", "paper"} <= set(t1)
    assert set(t1["parameter"]) == {"alpha_px", "u0_px", "theta_deg", "tx_mm", "tz_mm", "k0",
                                    "k1", "k2", "rms_px"}
    md = (out / "table2.md").read_text()
    assert "\\|Δ\\|max" in md and "| RMS |" in md and "paper wang2022 ΔX" in md
    assert "wins" in md
    man = json.loads((out / "reproduce.json").read_text())
    assert man["data"] == "analytic" and man["sigma_px"] == 0.43 and man["trials"] == 5


def test_table2_summary_rows_are_recomputed(analytic_reports):
    out, _ = analytic_reports
    t2 = pd.read_csv(out / "table2.csv")
    wide = tables.table2_wide(t2)
    rms = wide[wide["point"] == "RMS"].iloc[0]
    w = t2[t2["method"] == "wang2022"]
    assert float(rms["wang2022 ΔX"]) == pytest.approx(np.sqrt(np.mean(w["dX"] ** 2)), abs=5e-4)
    amax = wide[wide["point"] == "|Δ|max"].iloc[0]
    assert float(amax["paper wang2022 ΔX"]) == pytest.approx(0.84)      # the paper's own figure


def test_noise_free_trial_recovers_points_exactly():
    cams = protocol.DEFAULT_CAMERAS
    d = trial.analytic_data(cams, 0.0, seed=1, point=0, trial=0)
    rows, points, models = trial.evaluate(d, cams)
    w = points[points["method"] == "wang2022"]
    assert np.max(np.abs(w[["dX", "dY"]].to_numpy())) < 1e-8
    r = {x["method"]: x for x in rows}
    assert r["wang2022"]["status"] == "ok" and r["wang2022"]["rms_px_cam1"] < 1e-8
    for k in ("alpha_px", "tx_mm", "k2"):
        assert abs(r["wang2022"][f"err_cam1_{k}"]) < 1e-6 * max(1, abs(getattr(cams[0], k)))


#: Two-sided probability that a seeded check of a correct sampler fails: the bounds below
#: are the chi-square quantiles at ALPHA / 2 and 1 − ALPHA / 2.
ALPHA = 1e-6


def test_trial_uses_given_noise_and_same_test_pairs():
    """The test pixels are the exact projections plus N(0, σ²), σ = 0.43 px, i.i.d. per
    camera and point. Pooled over 20 trials × 2 cameras × 21 points (n = 840, about zero:
    the truth is known), Σ r² / σ² ~ χ²(n): the RMS must lie within √(χ²_{α/2, 1−α/2}(n) /
    n) × σ = [0.88, 1.12] × σ at α = 1e-6, and the mean within Φ⁻¹(1 − α/2) σ / √n."""
    cams = protocol.DEFAULT_CAMERAS
    d = trial.analytic_data(cams, 0.43, seed=3, point=2, trial=4)
    sig = 0.43
    n_cal = d.obs["wang2022"].shape[0]
    lo, hi = np.sqrt(stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], n_cal) / n_cal) * sig
    assert lo < d.detection_rms_px < hi, (d.detection_rms_px, lo, hi)
    r = []
    for t in range(20):
        dt = trial.analytic_data(cams, sig, seed=3, point=2, trial=t)
        for k in (0, 1):
            u = project(cams[k], protocol.TEST_POINTS_MM[:, 0], protocol.TEST_POINTS_MM[:, 1])
            r.append(dt.u_test_px[k] - u)
    r = np.concatenate(r)
    n = r.size
    lo, hi = np.sqrt(stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], n) / n) * sig
    assert n == 840 and lo < np.sqrt(np.mean(r ** 2)) < hi, (np.sqrt(np.mean(r ** 2)), lo, hi)
    assert abs(r.mean()) < stats.norm.isf(ALPHA / 2) * sig / np.sqrt(n), r.mean()
    d2 = trial.analytic_data(cams, 0.43, seed=3, point=2, trial=4)
    np.testing.assert_array_equal(d.u_test_px[0], d2.u_test_px[0])
    pd.testing.assert_frame_equal(d.obs["ma2014"], d2.obs["ma2014"])


def test_cli_reproduce_analytic(tmp_path):
    from experiments.cli_main import main

    assert main(["reproduce", "--data", "analytic", "--trials", "1", "--reports",
                 str(tmp_path), "--quiet"]) == 0
    assert (tmp_path / "table2.csv").is_file()
    assert main(["reproduce", "--data", "analytic", "--trials", "0", "--reports",
                 str(tmp_path), "--quiet"]) == 2


def test_verdict_names_winner_and_spread():
    trials = pd.DataFrame({"trial": [0, 0, 1, 1, 2, 2], "method": ["wang2022", "ma2014"] * 3,
                           "rms_x_mm": [0.4, 0.8, 0.5, 0.7, 0.45, 0.9],
                           "rms_y_mm": [0.6, 0.3, 0.5, 0.4, 0.7, 0.35]})
    s = tables.trials_summary(trials)
    v = tables.verdict(s)
    assert v[0].startswith("X: wang2022 wins") and "100% of trials" in v[0]
    assert v[1].startswith("Y: ma2014 wins") and "0% of trials" in v[1]
    m = s[(s["axis"] == "X") & (s["method"] == "ma2014")].iloc[0]
    assert m["diff_ma_minus_wang_mm"] == pytest.approx(np.mean([0.4, 0.2, 0.45]))


def test_auto_falls_back_to_analytic_only_without_the_renderer(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(reproduce, "RENDERER_PACKAGES", ("no_such_renderer_package",))
    assert reproduce.missing_renderer() == "no_such_renderer_package"
    result = reproduce.run(tmp_path, data="auto", trials=1, seed=5, progress=False)
    assert result["data"] == "analytic"
    assert "renderer is not installed (no module 'no_such_renderer_package')" in \
        capsys.readouterr().out


def test_auto_does_not_hide_a_renderer_failure(tmp_path, monkeypatch):
    """An installed renderer that fails raises; the run does not quietly become analytic."""
    from calib.errors import RenderError
    from experiments import rendered

    def broken(*args, **kwargs):
        raise RenderError("Mitsuba could not load the rig scene: boom")

    monkeypatch.setattr(reproduce, "missing_renderer", lambda: None)
    monkeypatch.setattr(rendered, "rendered_data", broken)
    with pytest.raises(RenderError, match="boom"):
        reproduce.run(tmp_path, data="auto", trials=2, seed=5, progress=False, workers=1)


# --- arms: (method, corrected) -------------------------------------------------------------

@pytest.fixture(scope="module")
def rig_illumination():
    from calib.lasers import illumination_from_rig
    from calib.rig import load_rig

    return illumination_from_rig(load_rig())


def _biased(d, ill, cams):
    """Noise-free analytic data with the bias model's own bias added to every u."""
    from dataclasses import replace

    from calib.bias_correction import observation_bias
    from calib.rod_bias import predict_image

    cam = {c.id: c for c in cams}
    obs = {m: o.assign(u=o["u"] + observation_bias(cam, o, ill, targets=d.targets[m]))
           for m, o in d.obs.items()}
    P = d.points_mm
    u = tuple(d.u_test_px[k] + np.array([predict_image(cams[k], [x], [y], ill).bias_px[0]
                                         for x, y in P]) for k in (0, 1))
    return replace(d, obs=obs, u_test_px=u)


def test_analytic_data_have_no_corrected_arm_unless_asked(rig_illumination):
    cams = protocol.DEFAULT_CAMERAS
    d = trial.analytic_data(cams, 0.0, seed=1, point=0, trial=0)
    assert not d.can_correct and trial.default_arms(d) == (False,)
    rows, points, models = trial.evaluate(d, cams)
    assert [(r["method"], r["corrected"]) for r in rows] == [("wang2022", False),
                                                             ("ma2014", False),
                                                             ("wang2022p", False)]
    assert set(models) == {("wang2022", False), ("ma2014", False), ("wang2022p", False)}
    assert not points["corrected"].any()
    from calib.errors import InputError
    with pytest.raises(InputError, match="corrected arm"):
        trial.evaluate(d, cams, corrected=(True,))
    d2 = trial.analytic_data(cams, 0.0, seed=1, point=0, trial=0, illumination=rig_illumination)
    assert d2.can_correct and trial.default_arms(d2) == (False, True)
    assert set(d2.targets) == set(protocol.METHODS)


def test_corrected_arm_removes_a_modelled_bias(rig_illumination):
    """Noise-free data carrying exactly the model's bias: the corrected arms recover the
    test points as well as on bias-free data, the uncorrected ones do not (a correction
    that did nothing would fail). ma2014's cubic cannot hold Eq. 7's k2: it is not exact
    even bias-free, hence the comparison with its bias-free run."""
    cams = protocol.DEFAULT_CAMERAS
    d0 = trial.analytic_data(cams, 0.0, seed=1, point=0, trial=0, illumination=rig_illumination)
    free = {x["method"]: x for x in trial.evaluate(d0, cams, corrected=(False,))[0]}
    d = _biased(d0, rig_illumination, cams)
    rows, points, models = trial.evaluate(d, cams)
    assert set(models) == set(trial.arms())
    r = {(x["method"], x["corrected"]): x for x in rows}
    assert all(x["status"] == "ok" for x in rows), rows
    for m in protocol.METHODS:
        assert r[(m, True)]["bias_iterations"] >= 1 and r[(m, False)]["bias_iterations"] == 0
        for ax in ("rms_x_mm", "rms_y_mm"):
            left = abs(r[(m, True)][ax] - free[m][ax])
            assert left < 0.005, (m, ax, left)
            assert abs(r[(m, False)][ax] - free[m][ax]) > 10 * left, (m, ax)
    w = points[(points["method"] == "wang2022") & points["corrected"]]
    assert len(w) == 21 and np.isfinite(w["sigma_X"]).all()


def test_summary_and_verdict_per_arm():
    """Four arms: ma − wang paired within each correction, corrected − uncorrected per method."""
    rows = []
    for t, (w0, m0, w1, m1) in enumerate([(1.2, 0.4, 0.10, 0.25), (1.3, 0.35, 0.12, 0.27),
                                          (1.1, 0.38, 0.11, 0.24)]):
        rows += [{"trial": t, "method": "wang2022", "corrected": False, "rms_x_mm": w0},
                 {"trial": t, "method": "ma2014", "corrected": False, "rms_x_mm": m0},
                 {"trial": t, "method": "wang2022", "corrected": True, "rms_x_mm": w1},
                 {"trial": t, "method": "ma2014", "corrected": True, "rms_x_mm": m1}]
    df = pd.DataFrame(rows).assign(rms_y_mm=lambda d: d["rms_x_mm"] / 2)
    s = tables.trials_summary(df)
    x = s[s["axis"] == "X"].set_index("arm")
    assert list(x.index) == ["wang2022", "ma2014", "wang2022 corrected", "ma2014 corrected"]
    assert x.loc["ma2014 corrected", "diff_ma_minus_wang_mm"] == pytest.approx(
        np.mean([0.15, 0.15, 0.13]))
    assert x.loc["wang2022 corrected", "diff_corr_minus_uncorr_mm"] == pytest.approx(
        np.mean([0.10 - 1.2, 0.12 - 1.3, 0.11 - 1.1]))
    v = tables.verdict(s)
    assert v[0].startswith("X: ma2014 wins") and v[2].startswith("X, corrected: wang2022 wins")
    assert any(line.startswith("X: the correction changes wang2022's RMS by -1.")
               for line in v)
    wide = tables.fmt_summary(s)
    assert list(wide.columns[:2]) == ["arm", "axis"]


def test_random_part_is_the_pooled_spread_per_rod():
    from experiments import corrected_accuracy as ca

    rng = np.random.default_rng(0)
    base = pd.DataFrame({"camera": [1, 1, 2], "translation": [0, 0, 0], "rod": [0, 1, 0]})
    offsets = np.array([5.0, -3.0, 100.0])              # per-rod bias: must not count
    obs = [base.assign(u=offsets + rng.normal(0, 0.05, 3)) for _ in range(400)]
    sig = ca.random_part_px(obs)
    assert sig["dof"] == 3 * 399 and sig["n_rods"] == 3
    assert sig["sigma_px"] == pytest.approx(0.05, rel=0.06)   # 1197 dof: ±2 % at 1σ
    assert sig["sigma_robust_px"] == pytest.approx(0.05, rel=0.1)
    obs[0] = obs[0].assign(u=obs[0]["u"] + [8.0, 0, 0])      # one rod matched to a neighbour
    bad = ca.random_part_px(obs)
    assert bad["sigma_px"] > 3 * 0.05 and bad["sigma_robust_px"] == pytest.approx(0.05, rel=0.1)


@pytest.mark.slow   # ~7 s of CPU for both: 3 x 4000 simulated checks each
@pytest.mark.parametrize("n_rendered, sigma_dof", [(10, 1008), (50, 30)])
def test_corrected_accuracy_tolerance_holds_its_rate_over_repeated_checks(n_rendered,
                                                                          sigma_dof):
    """The check's tolerance (experiments.corrected_accuracy.ratio_se) over 4000 simulated
    checks, equal true means. (10, 1008): shaped like reports/corrected_accuracy.md (10
    rendered trials, RMS X 0.125 ± 0.034 mm; 100 analytic ones, sd 0.027 mm; σ from 1008
    dof); (50, 30): a σ known from 30 dof only, whose term then dominates. The standard
    error matches the observed spread of the ratio (4000 repetitions: ±1.1 % at 1σ; bound
    4 %), and the check fails a correct rendering at its nominal two-sided rate 4.55 %
    (binomial sd 0.33 %; bound ±4 sd: [3.2, 5.9] %). Measured: a z = 2 bound without
    Student's t fails 7 % at 10 trials; without the σ term the spread is 3 × the standard
    error at 30 dof. At a true ratio of 2 (the uncorrected arm is ~4) the check fails
    nearly always; at 1.5 it fails only 76 % of 10-trial checks: 10 trials resolve ~±20 %."""
    from experiments import corrected_accuracy as ca

    rng = np.random.default_rng([20221, n_rendered])
    reps = 4000

    def simulate(true_ratio):
        out = []
        for _ in range(reps):
            a = rng.normal(0.125 * true_ratio, 0.034, n_rendered)
            b = rng.normal(0.125, 0.027, 100) * np.sqrt(rng.chisquare(sigma_dof) / sigma_dof)
            out.append(ca.ratio_se(a, b, sigma_dof))
        return pd.DataFrame(out)

    h0 = simulate(1.0)
    spread = h0["ratio"].std(ddof=1) / np.sqrt(np.mean(h0["se"] ** 2))
    assert abs(spread - 1) < 0.04, spread
    fail = np.mean(np.abs(h0["ratio"] - 1) > h0["tolerance"])
    assert 0.032 < fail < 0.059, fail
    h1 = simulate(2.0)
    assert np.mean(np.abs(h1["ratio"] - 1) > h1["tolerance"]) > 0.95


def test_corrected_accuracy_check_uses_the_ratios_standard_error(monkeypatch):
    """check(): per axis the ratio, its standard error (ratio_se with the σ's dof) and the
    verdict; a rendered arm at the analytic level passes, one at the uncorrected level
    (4 × the analytic RMS, reports/layouts.md: 0.514 vs 0.125 mm) fails."""
    from experiments import corrected_accuracy as ca

    rng = np.random.default_rng(3)

    def draws(mean, sd, n):                    # exactly this mean and sd
        z = rng.normal(0, 1, n)
        return mean + sd * (z - z.mean()) / z.std(ddof=1)

    ref = pd.DataFrame({"trial": range(100), "rms_x_mm": draws(0.125, 0.027, 100),
                        "rms_y_mm": draws(0.053, 0.009, 100)})
    monkeypatch.setattr(ca, "analytic_reference", lambda *a, **k: ref)
    sigma = {"sigma_px": 0.055, "sigma_robust_px": np.nan, "dof": 1008, "n_rods": 112,
             "n_trials": 10}

    def rows(scale):
        return pd.DataFrame({"status": "ok", "method": "wang2022", "corrected": True,
                             "rms_x_mm": scale * draws(0.125, 0.034, 10),
                             "rms_y_mm": scale * draws(0.053, 0.009, 10)})

    r1 = rows(1.0)
    good = ca.check(r1, None, None, sigma, seed=1, trials=100)
    assert good["passed"] and good["rendered_trials"] == 10, good
    for axis in ("X", "Y"):
        want = ca.ratio_se(r1[f"rms_{axis.lower()}_mm"], ref[f"rms_{axis.lower()}_mm"], 1008)
        got = good["axes"][axis]
        assert (got["ratio"], got["ratio_se"], got["tolerance"]) == (
            want["ratio"], want["se"], want["tolerance"])
    # 17 % over with 10 trials is within 2 standard errors (~0.21); 10 % over with 200
    # trials is not (~0.08)
    assert ca.check(rows(1.17), None, None, sigma, seed=1, trials=100)["axes"]["X"]["within"]
    many = pd.concat([rows(1.10)] * 20, ignore_index=True)
    assert not ca.check(many, None, None, sigma, seed=1, trials=100)["axes"]["X"]["within"]
    bad = ca.check(rows(4.0), None, None, sigma, seed=1, trials=100)
    assert not bad["passed"] and not bad["axes"]["X"]["within"]
    assert "NOT within" in "\n".join(ca.lines(bad))


def test_layout_summary_pairs_trials():
    from experiments import layouts

    rows = pd.DataFrame([{"layout": lay, "trial": t, "method": "wang2022", "corrected": c,
                          "status": "ok", "rms_x_mm": x + t * 0.01, "rms_y_mm": x / 2}
                         for t in range(3) for lay, c, x in
                         (("rig", False, 0.5), ("zigzag", False, 1.2), ("rig", True, 0.1),
                          ("zigzag", True, 0.12))])
    s = layouts.summary(rows)
    z = s[(s["layout"] == "zigzag") & (s["axis"] == "X")].set_index("arm")
    assert z.loc["wang2022", "diff_vs_rig_mm"] == pytest.approx(0.7)
    assert z.loc["wang2022 corrected", "diff_sd_mm"] == pytest.approx(0.0, abs=1e-12)
    w = layouts.wide(s).set_index("arm")
    assert "RMS X zigzag (mm)" in w.columns and "X: zigzag − rig (mm)" in w.columns
    assert w.loc["wang2022", "X: zigzag − rig (mm)"] == "+0.700 ± 0.000"   # mean ± its SE
    noisy = rows.copy()
    noisy.loc[(noisy.layout == "zigzag") & noisy.corrected, "rms_x_mm"] = [0.1, 0.3, 0.0]
    wn = layouts.wide(layouts.summary(noisy)).set_index("arm")
    assert wn.loc["wang2022 corrected", "X: zigzag − rig (mm)"].endswith("(n.s.)")
    assert layouts.overrides("zigzag") == {"target": {"placement": "zigzag"}}
    from calib.errors import InputError
    with pytest.raises(InputError, match=r"--compare-layout no/such/layout\.toml: no such file"):
        layouts.overrides("no/such/layout.toml")


@pytest.mark.slow
@pytest.mark.render
def test_rendered_reproduce_four_arms_and_two_layouts(tmp_path):
    """One rendered trial at an explicit placement, compared with the zigzag: every arm in
    every report, the layouts table, the corrected-accuracy check (its figures are not
    asserted: one trial says nothing about 15 %)."""
    pytest.importorskip("mitsuba")
    rig = tmp_path / "rig.toml"
    rig.write_text("[target]\ntranslations = 4\nplacement = [[-450.0, -300.0], "
                   "[-400.0, -100.0], [-450.0, 100.0], [-400.0, 300.0]]\n")
    out = tmp_path / "r"
    reproduce.run(out, data="rendered", trials=2, rig_path=rig, progress=False,
                  accuracy_trials=5)
    tr = pd.read_csv(out / "trials.csv")
    assert set(zip(tr["layout"], tr["method"], tr["corrected"])) == {
        (lay, m, c) for lay in ("rig", "zigzag") for m, c in trial.arms()}
    assert (tr["status"] == "ok").all(), tr[tr["status"] != "ok"]["detail"].tolist()
    assert (tr.loc[tr["corrected"], "bias_iterations"] >= 1).all()
    t2 = pd.read_csv(out / "table2.csv")
    n_m = len(protocol.METHODS)
    assert len(t2) == 2 * n_m * 21 and t2["corrected"].sum() == n_m * 21
    md = (out / "table2.md").read_text()
    assert "wang2022 corrected ΔX" in md and "renderer Monte Carlo seed" in md
    t1 = pd.read_csv(out / "table1.csv")
    assert set(zip(t1["method"], t1["corrected"])) == set(trial.arms())
    lay = (out / "layouts.md").read_text()
    assert "RMS X zigzag (mm)" in lay and "explicit list of 4 placements" in lay
    assert "sensor noise" in lay and "The planner's prediction" in lay
    assert lay.count("| zigzag | wang2022") == 2 and lay.count("| rig | wang2022") == 2
    acc = (out / "corrected_accuracy.md").read_text()
    assert "random part of the detection error" in acc
    man = json.loads((out / "reproduce.json").read_text())
    assert man["render_seed_per_trial"] and len(man["arms"]) == 2 * n_m
    assert man["corrected_accuracy"]["analytic_trials"] == 5


@pytest.mark.parametrize("listed", [True, False])
def test_a_later_run_removes_the_earlier_runs_reports_only(tmp_path, listed):
    """An analytic run over a rendered run's folder leaves one run's reports, not two: the
    earlier run's layouts.md / line_profiles.png go; a user's file stays. ``listed``: the
    earlier reproduce.json names its files (False: a manifest from before that list)."""
    import json as _json

    out = tmp_path / "rep"
    out.mkdir()
    earlier = ["layouts.md", "line_profiles.png", "corrected_accuracy.md", "table1.md",
               "reproduce.json"]
    for name in earlier[:-1] + ["notes.md"]:
        (out / name).write_text("earlier\n")
    (out / "reproduce.json").write_text(_json.dumps({"files": earlier} if listed else {}))
    result = reproduce.run(out, data="analytic", trials=2, seed=5, progress=False)
    assert result["removed"] == ["corrected_accuracy.md", "layouts.md", "line_profiles.png"]
    assert sorted(p.name for p in out.iterdir()) == sorted(
        {Path(f).name for f in result["files"]} | {"notes.md"})
    assert (out / "notes.md").read_text() == "earlier\n"
    assert _json.loads((out / "reproduce.json").read_text())["files"] == [
        Path(f).name for f in result["files"]]
    assert any("removed layouts.md" in line for line in reproduce.summary_lines(result))
