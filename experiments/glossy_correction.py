"""Why the correction misses the floor on glossy rods: one input swapped for the truth at a time.

SYNOPSIS::

    nice .venv/bin/python -m experiments.glossy_correction --finishes plastic_0.2,metal_0.2 \\
        --trials 8 --out /tmp/glossy_correction.csv

For each finish of ``experiments/rod_surface.toml`` (the sweep's own rig, exposure, spp and
seeds: trial ``k`` here is the sweep's trial ``k``) and each rendered trial, wang2022 is
calibrated and scored on Table 2's 21 points (RMS of X and Y against the truth, mm) with
the observed centres ``u`` corrected in several ways, each differing from the next in one
input (the house method, ``docs/findings.md`` §9):

``sweep``
    :func:`calib.bias_correction.calibrate_corrected` and ``measure_corrected``: what the
    sweep's corrected arm runs (the loop at the estimated cameras).
``true_bias``
    (a) ``u - b_nf``, one fit, no loop: ``b_nf`` is the detector's centre on a noise-free
    render (``--nf-spp``, expected DN, no sensor noise) minus the truth, per calibration
    rod and test rod; rods the noise-free detector flags are dropped.
``true_bias_kept``
    (a) on the rods the floors below use (the model's at the true cameras, and ``b_nf``
    finite): the like-for-like comparison with ``het_kept``.
``exact_cal``
    the calibration from the true ``u`` of those rods, scored with the test pairs ``u -
    b_nf``: the test pairs' share of (a) (``het_exact_cal``: the floor's).
``model_true_cams``
    (b) ``u - b`` with the bias model evaluated at the true cameras, one fit.
``model_true_cams_drop``
    (b) with the rods the corrected calibration leaves out (the model flags them, or puts
    their spot off the rod: :func:`calib.bias_correction.observation_bias`) dropped.
``*_test_exact``
    the same calibration, scored with exact test pairs (the truth projected): the
    calibration's share of the error.
``iid_full``, ``iid_kept``, ``het_kept``
    (d) floors: the truth plus i.i.d. N(0, σ²) on every calibration rod (``iid_full``: the
    summary's floor), on this trial's kept rods only (``iid_kept``), and per-rod
    N(0, s_i²) with ``s_i`` each rod's (and each test rod's) own spread over the trials
    (``het_kept``: the heteroscedastic floor; ``s_i²`` is unbiased, so the floor's mean
    square is unbiased too), :data:`REPS` draws per trial; ``het_kept_test_exact`` its
    calibration scored with exact test pairs, ``het_exact_cal`` the exact calibration
    scored with its noisy test pairs (the floor's two shares).
``iid_corrected``, ``iid_corrected_rows``
    (e) the sweep's corrected arm on the noise-free detections ``u_true + b_nf`` plus i.i.d.
    N(0, σ²) (the renders' Monte Carlo noise swapped for the noise the floor assumes, the
    bias kept), :data:`CORRECTED_REPS` draws per trial; and its floor, the truth plus the same
    draws on the rows the loop's last fit kept, uncorrected: what the correction adds.
``ref_noise``, ``ref_noise_rows``
    (f) the reference's own Monte Carlo noise alone: ``u_true + b_nf`` plus the same kind
    of draws, corrected by ``b_nf2``, the reference rendered at a second seed (one fit), and
    the truth plus the same draws on those rows: what (e) would show were the model exact
    and the reference noisy by ``sqrt(2)`` times its own noise (stats: ``nf_mc_rms_px``).

It also prints (c) each rod's noise-dependent bias: its mean detected ``u`` over the trials
minus the noise-free detection, against the standard error of that mean.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from .glossy_correction_report import write_report

ROOT = Path(__file__).resolve().parents[1]
#: Noise draws per trial for the synthetic floors (ours: with 5, plastic 0.2's
#: heteroscedastic floor came out 0.502 ± 0.031 mm, 2.2 SE below 25 draws' 0.577 ± 0.015;
#: a few rods of s_i 0.3-0.5 px, whose glints the noise splits or not, carry much of it).
REPS = 25
#: Draws per trial of the corrected arm on i.i.d. noise (``iid_corrected``; ours: each is a
#: whole corrected calibration, ~3x an uncorrected one, so fewer than the floors' REPS).
CORRECTED_REPS = 5
#: Samples per pixel of the noise-free renders (ours: MC noise ~1/4 of the sweep's 256 spp).
NF_SPP = 4096
KEY = ["camera", "translation", "rod"]


def _rms(model, u1, u2, P, corrected=False):
    from calib.bias_correction import measure_corrected

    if corrected:
        X, Y, _ = measure_corrected(model, u1, u2, on_invalid="nan")
    else:
        X, Y = model.measure(u1, u2, on_invalid="nan")
    return (math.sqrt(float(np.nanmean((X - P[:, 0]) ** 2))),
            math.sqrt(float(np.nanmean((Y - P[:, 1]) ** 2))))


def expected_dn(line, sensor):
    """Noise-free DN of a radiance line: ``dark + g · exposure · L``, clipped at the ADC top
    (``sim/noise.py``'s mean, without shot, read and quantisation noise)."""
    dn = sensor.dark_offset_dn + sensor.gain_dn_per_e * np.minimum(
        sensor.exposure * np.asarray(line, float), sensor.full_well_e)
    return np.minimum(dn, 2 ** sensor.bit_depth - 1)


def _sets(pos):
    return [(int(t), g.sort_values("rod")[["X_w", "Y_w"]].to_numpy(float))
            for t, g in pos.groupby("translation", sort=True)]


def noise_free_bias(rig, pos, spp, seed=None, name="b_nf"):
    """``camera, translation, rod, <name>`` (px): the detector (:func:`experiments.rendered.
    detect_u`) on a noise-free ``spp`` render of every image of ``pos`` (render seed ``seed``,
    default the rig's ``sensor.seed``), minus the truth."""
    from sim.render import render_lines
    from sim.truth import ground_truth

    from .rendered import detect_u

    sets = _sets(pos)
    tr = ground_truth(rig, pos).set_index(KEY)["u_true"]
    rows = []
    for cam in rig.cameras:
        lines = render_lines(rig, [xy for _, xy in sets], cam.id, spp=spp,
                             seed=rig.sensor.seed if seed is None else seed)
        for (t, xy), line in zip(sets, lines):
            u = detect_u(rig, cam, expected_dn(line, rig.sensor), xy[:, 0], xy[:, 1])
            rows += [(cam.id, t, r, u[r] - tr[(cam.id, t, r)]) for r in range(len(xy))]
    return pd.DataFrame(rows, columns=[*KEY, name])


def model_bias(rig, pos, ill):
    """``camera, translation, rod, b_model, model_amb``: the bias model at the true cameras
    (:func:`calib.bias_correction.observation_bias`; ``model_amb``: a row the corrected
    calibration leaves out, its ``ambiguous``)."""
    from calib.bias_correction import observation_bias

    obs = pd.concat([pos.assign(camera=cam.id) for cam in rig.cameras], ignore_index=True)
    b, amb = observation_bias({c.id: c for c in rig.cameras}, obs.assign(u=0.0), ill,
                              ambiguous=True)
    return obs[KEY].assign(b_model=b, model_amb=amb)


def finish_tables(pt, cfg, trials, nf_spp):
    """Every trial's calibration and test observations of one sweep point, joined with the
    truth, the noise-free bias and the model's bias at the true cameras."""
    from calib.lasers import illumination_from_rig
    from sim.truth import ground_truth

    from . import rendered

    rig = rendered.load_rig(overrides=pt.overrides)
    ill = illumination_from_rig(rig)
    pos = rig.target.positions()[["translation", "rod", "X_w", "Y_w"]]
    P = None
    cal, test, data = [], [], []
    for k in range(trials):
        d = rendered.rendered_data(rig, spp=cfg.spp, seed=cfg.seed, point=pt.index, trial=k,
                                   vary_render_seed=cfg.vary_render_seed)
        P = d.points_mm
        cal.append(d.obs["wang2022"].assign(trial=k))
        for c, u in zip((1, 2), d.u_test_px):
            test.append(pd.DataFrame({"camera": c, "translation": np.arange(len(P)), "rod": 0,
                                      "u": u, "trial": k}))
        data.append(d)
    tpos = pd.DataFrame({"translation": np.arange(len(P)), "rod": 0, "X_w": P[:, 0],
                         "Y_w": P[:, 1]})
    out = []
    for obs, p in ((pd.concat(cal), pos), (pd.concat(test), tpos)):
        tr = ground_truth(rig, p)[[*KEY, "u_true"]]
        obs = (obs.drop(columns=[c for c in ("X_w", "Y_w") if c in obs])
               .merge(p, on=["translation", "rod"]).merge(tr, on=KEY)
               .merge(noise_free_bias(rig, p, nf_spp), on=KEY)
               .merge(noise_free_bias(rig, p, nf_spp, rig.sensor.seed + 1, "b_nf2"), on=KEY)
               .merge(model_bias(rig, p, ill), on=KEY))
        out.append(obs.sort_values(["trial", *KEY], kind="stable").reset_index(drop=True))
    return rig, ill, out[0], out[1], data


def per_rod_sigma(df):
    """Each rod's spread of ``u`` over the trials (ddof 1; the pooled σ where seen once)."""
    g = df[np.isfinite(df["u"])].groupby(KEY)["u"]
    dev = df["u"] - g.transform("mean")
    n = g.transform("size")
    pooled = math.sqrt(float((dev[n >= 2] ** 2).sum()) / float((g.size()[g.size() >= 2] - 1).sum()))
    s = g.std().rename("s_px").reset_index()
    s["s_px"] = s["s_px"].fillna(pooled)
    return s, pooled


def noise_dependent_bias(df):
    """Per rod: mean over trials of ``u - u_true - b_nf`` (the noisy detector's offset from the
    noise-free one), its RMS over rods and the RMS a zero offset would give (SE of the means)."""
    g = df.assign(e=df["u"] - df["u_true"] - df["b_nf"]).dropna(subset=["e"]).groupby(KEY)["e"]
    m, s, n = g.mean(), g.std(), g.size()
    ok = n >= 2
    return (math.sqrt(float((m[ok] ** 2).mean())),
            math.sqrt(float((s[ok] ** 2 / n[ok]).mean())))


def run_finish(pt, cfg, trials, nf_spp, reps=REPS, corrected_reps=CORRECTED_REPS):
    """Rows ``finish, trial, arm, rms_x_mm, rms_y_mm`` (module docstring) and a dict of
    per-finish statistics."""
    from calib.bias_correction import calibrate_corrected
    from calib.stereo import calibrate

    from .corrected_accuracy import random_part_px

    rig, ill, cal, test, data = finish_tables(pt, cfg, trials, nf_spp)
    fit = functools.partial(calibrate, method="wang2022")
    s_rod, _ = per_rod_sigma(cal)
    s_test, _ = per_rod_sigma(test)
    sigma = random_part_px([c.drop(columns="trial") for _, c in cal.groupby("trial")])["sigma_px"]
    full = rig.target.positions()[["translation", "rod", "X_w", "Y_w"]]
    from sim.truth import ground_truth
    full = full.merge(ground_truth(rig, full)[[*KEY, "u_true"]], on=["translation", "rod"])
    cols = [*KEY, "X_w", "Y_w", "u"]
    rows, n_out = [], []
    for k, d in enumerate(data):
        P = d.points_mm
        c = cal[cal["trial"] == k].reset_index(drop=True)
        t = test[test["trial"] == k].sort_values(["camera", "translation"])
        tu = {cam: t[t["camera"] == cam] for cam in (1, 2)}
        exact = [tu[cam]["u_true"].to_numpy() for cam in (1, 2)]

        def add(arm, xy, k=k):
            rows.append({"finish": pt.sweep, "trial": k, "arm": arm,
                         "rms_x_mm": xy[0], "rms_y_mm": xy[1]})

        m = calibrate_corrected(c[cols], ill, fit, targets=d.targets["wang2022"])
        add("sweep", _rms(m, *d.u_test_px, P, corrected=True))
        add("sweep_test_exact", _rms(m, *exact, P))
        n_out.append(m.fit_info["bias_correction"]["n_left_out"])
        for arm, col, drop in (("true_bias", "b_nf", False), ("model_true_cams", "b_model", False),
                               ("model_true_cams_drop", "b_model", True)):
            keep = np.isfinite(c[col].to_numpy(float))
            if drop:
                keep &= ~c["model_amb"].to_numpy(bool)
            m = fit(c[keep].assign(u=c["u"] - c[col])[cols])
            tt = [(tu[cam]["u"] - tu[cam][col].fillna(0.0)).to_numpy() for cam in (1, 2)]
            add(arm, _rms(m, *tt, P))
            add(arm + "_test_exact", _rms(m, *exact, P))
        keep = (np.isfinite(c["b_model"]) & ~c["model_amb"]).to_numpy()
        kept = c[keep].merge(s_rod, on=KEY)
        both = kept[np.isfinite(kept["b_nf"])]
        tb = [(tu[cam]["u"] - tu[cam]["b_nf"]).to_numpy() for cam in (1, 2)]
        add("true_bias_kept", _rms(fit(both.assign(u=both["u"] - both["b_nf"])[cols]), *tb, P))
        m_exact = fit(kept.assign(u=kept["u_true"])[cols])
        add("exact_cal", _rms(m_exact, *tb, P))
        st = [tu[cam].merge(s_test, on=KEY)["s_px"].to_numpy() for cam in (1, 2)]
        rng = np.random.default_rng([cfg.seed, pt.index, k, 16])
        for _ in range(int(reps)):
            for arm, obs, s_cal, s_t in (
                    ("iid_full", full, sigma, [sigma, sigma]),
                    ("iid_kept", kept, sigma, [sigma, sigma]),
                    ("het_kept", kept, kept["s_px"].to_numpy(), st)):
                m = fit(obs.assign(u=obs["u_true"] + rng.normal(0.0, 1.0, len(obs)) * s_cal)[cols])
                tt = [exact[i] + rng.normal(0.0, 1.0, len(exact[i])) * s_t[i] for i in (0, 1)]
                add(arm, _rms(m, *tt, P))
            add("het_kept_test_exact", _rms(m, *exact, P))
            add("het_exact_cal", _rms(m_exact, *tt, P))
        for arm, xy in iid_corrected_arm(c, tu, exact, sigma, ill, fit, d.targets["wang2022"],
                                      P, np.random.default_rng([cfg.seed, pt.index, k, 17]),
                                      corrected_reps):
            add(arm, xy)
        for arm, xy in reference_noise_arm(c, tu, exact, sigma, fit, P, np.random.default_rng(
                [cfg.seed, pt.index, k, 18]), corrected_reps):
            add(arm, xy)
    nd, nd_se = noise_dependent_bias(cal)
    ndt, ndt_se = noise_dependent_bias(test)
    stats = {"finish": pt.sweep, "trials": trials, "spp": cfg.spp, "sigma_px": sigma,
             "sigma_test_px": float(np.sqrt((s_test["s_px"] ** 2).mean())),
             "noise_bias_rms_px": nd, "noise_bias_se_px": nd_se,
             "noise_bias_test_rms_px": ndt, "noise_bias_test_se_px": ndt_se,
             "n_model_amb": int(cal["model_amb"].sum()), "n_obs": len(cal),
             "n_left_out_sweep": int(sum(n_out)),
             "model_minus_nf_rms_px": math.sqrt(float(np.nanmean(
                 (cal["b_model"] - cal["b_nf"])[~cal["model_amb"]] ** 2))),
             "nf_mc_rms_px": _reference_noise(cal),
             "model_minus_nf_test_rms_px": math.sqrt(float(np.nanmean(
                 (test["b_model"] - test["b_nf"]) ** 2)))}
    return rows, stats


def _reference_noise(cal):
    # the noise-free reference's own Monte Carlo part, px: RMS over the calibration rods of
    # (b_nf - b_nf2) / sqrt(2), two render seeds (each rod once)
    d = cal.drop_duplicates(KEY)
    e = (d["b_nf"] - d["b_nf2"]).to_numpy(float)
    return math.sqrt(float(np.nanmean(e ** 2)) / 2.0)


def reference_noise_arm(c, tu, exact, sigma, fit, P, rng, reps):
    """Arm (f) and its floor (module docstring): ``(arm, (rms_x_mm, rms_y_mm))`` per draw.
    ``c``, ``tu``, ``exact``, ``sigma``, ``P`` as :func:`iid_corrected_arm`, with ``b_nf2``
    (the reference at a second render seed) beside ``b_nf``; ``fit``: one uncorrected fit."""
    cols = [*KEY, "X_w", "Y_w", "u"]
    both = c[np.isfinite(c["b_nf"]) & np.isfinite(c["b_nf2"])]
    b_t = [(tu[cam]["b_nf"] - tu[cam]["b_nf2"]).to_numpy() for cam in (1, 2)]
    for _ in range(int(reps)):
        noise = rng.normal(0.0, sigma, len(both))
        t_noise = [rng.normal(0.0, sigma, len(v)) for v in exact]
        m = fit(both.assign(u=both["u_true"] + both["b_nf"] - both["b_nf2"] + noise)[cols])
        yield "ref_noise", _rms(m, *[x + b + e for x, b, e in zip(exact, b_t, t_noise)], P)
        floor = fit(both.assign(u=both["u_true"] + noise)[cols])
        yield "ref_noise_rows", _rms(floor, *[np.where(np.isfinite(b), x + e, np.nan)
                                             for x, b, e in zip(exact, b_t, t_noise)], P)


def iid_corrected_arm(c, tu, exact, sigma, ill, fit, targets, P, rng, reps):
    """Arm (e) and its floor (module docstring): ``(arm, (rms_x_mm, rms_y_mm))`` per draw.

    ``c``: a trial's calibration rows (``camera, translation, rod, X_w, Y_w, u_true, b_nf``,
    px, b_nf NaN where the noise-free detector drops the rod); ``tu``: camera -> its test
    rows in the order of ``P`` (``u_true, b_nf``); ``exact``: the two cameras' true test u;
    ``sigma`` (px); ``fit``: the uncorrected calibration; ``targets``: as
    :func:`calib.bias_correction.calibrate_corrected`; ``P`` (21, 2) mm; ``rng``: its own
    stream, so that the other arms keep their draws."""
    from calib.bias_correction import calibrate_corrected

    cols = [*KEY, "X_w", "Y_w", "u"]
    nf = c[np.isfinite(c["b_nf"])]
    nf_test = [tu[cam]["u_true"].to_numpy() + tu[cam]["b_nf"].to_numpy() for cam in (1, 2)]
    for _ in range(int(reps)):
        noise = rng.normal(0.0, sigma, len(nf))
        last = {}

        def fit_kept(obs, last=last):             # the rows of the loop's last fit
            last["obs"] = obs
            return fit(obs)

        m = calibrate_corrected(nf.assign(u=nf["u_true"] + nf["b_nf"] + noise)[cols], ill,
                                fit_kept, targets=targets)
        t_noise = [rng.normal(0.0, sigma, len(v)) for v in nf_test]
        yield "iid_corrected", _rms(m, *[v + e for v, e in zip(nf_test, t_noise)], P,
                                    corrected=True)
        kept = nf.assign(u=nf["u_true"] + noise).merge(last["obs"][KEY], on=KEY)
        yield "iid_corrected_rows", _rms(fit(kept[cols]), *[
            np.where(np.isfinite(v), x + e, np.nan) for v, x, e in zip(nf_test, exact, t_noise)],
            P)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--finishes", default="plastic_0.2,metal_0.2")
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--nf-spp", type=int, default=NF_SPP)
    ap.add_argument("--spp", type=int, default=None,
                    help="samples per pixel of the trials' renders (default: the sweep's)")
    ap.add_argument("--out", required=True, help="CSV of every (finish, trial, arm) row")
    ap.add_argument("--report", default=str(ROOT / "reports" / "glossy_correction.md"))
    ap.add_argument("--from-csv", action="store_true",
                    help="report --out and its .stats.csv without computing")
    a = ap.parse_args(argv)
    stats_path = Path(a.out).with_suffix(".stats.csv")
    if a.from_csv:
        write_report(pd.read_csv(a.out), pd.read_csv(stats_path), a.report, argv)
        return 0
    from sim.mitsuba_env import configure_llvm_path
    configure_llvm_path()
    from . import config as cfgmod

    cfg = cfgmod.load_config(ROOT / "experiments" / "rod_surface.toml")
    if a.spp is not None:
        if a.spp < 1:
            ap.error(f"--spp must be a positive integer, not {a.spp}")
        cfg = dataclasses.replace(cfg, spp=a.spp)
    points = {p.sweep: p for p in cfg.points()}
    rows, stats = [], []
    for name in a.finishes.split(","):
        r, s = run_finish(points[name], cfg, a.trials, a.nf_spp)
        rows += r
        stats.append(s)
        print(pd.Series(s).to_string(), flush=True)
        df = pd.DataFrame(r)
        print(df.groupby("arm", sort=False)[["rms_x_mm", "rms_y_mm"]].mean().round(3)
              .to_string(), flush=True)
    pd.DataFrame(rows).to_csv(a.out, index=False)
    pd.DataFrame(stats).to_csv(stats_path, index=False)
    write_report(pd.DataFrame(rows), pd.DataFrame(stats), a.report, argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
