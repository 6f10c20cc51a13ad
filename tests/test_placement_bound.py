"""The information bound on wang2022p's placement offsets (experiments.placement_bound) and
the figures of reports/placement_bound.md (issue 15).

Deterministic: the bound from the Fisher information (central differences of
calib.model.project) against the covariance the fit reports at the truth, the gauge's
null space and floor, and every figure of the report's design table recomputed to its
printed digits. Statistical (separate): a short Monte Carlo of the issue's design
against the bound."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from experiments import placement_bound as pb
from experiments import placement_bound_study as study

REPORT = Path(__file__).resolve().parents[1] / "reports" / "placement_bound.md"


@pytest.fixture(scope="module")
def issue():
    P = study.DESIGNS[0].positions()
    return P, pb.fisher_bound(P, study.S_MM, study.SIGMA_PX)


def _design_rows() -> dict:
    rows = {}
    for line in REPORT.read_text().splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 11 and cells[1].isdigit():
            rows[cells[0]] = cells
    return rows


def test_fisher_bound_equals_the_fits_own_covariance(issue):
    """Two independent computations: this module's Jacobian by central differences and
    the joint fit's analytic one (calib.placement_fit), at the truth."""
    P, b = issue
    fit = pb.fit_bound(P, study.S_MM, study.SIGMA_PX)
    assert fit == pytest.approx(b.rms_mm, rel=1e-6)
    assert b.rms_mm == pytest.approx(0.184212, abs=1e-6)


def test_gauge_is_three_unseen_directions_and_its_floor_misses_the_target(issue):
    P, b = issue
    assert b.null_dim == 3
    sd = pb.motion_sd(b, P)
    for m in ("shift X", "shift Y"):          # along the gauge the posterior is the prior
        assert sd[m] == pytest.approx(1.0, abs=1e-9)
    # the floor is above the common shift's own share S / sqrt(n) and above the target
    assert b.floor_rms_mm >= study.S_MM / math.sqrt(7) - 1e-12
    assert b.floor_rms_mm > study.TARGET_MM
    # the floor is the bound's limit as σ → 0 (the fit floors σ at 0.01 px: Fisher only);
    # at 1e-5 px the scale and shear are seen to 0.2 % (below ~1e-6 px the differences'
    # own noise, ~1e-8 of J, starts to read as information along the gauge)
    small = pb.fisher_bound(P, study.S_MM, 1e-5)
    assert b.floor_rms_mm < small.rms_mm < 1.005 * b.floor_rms_mm


def test_five_least_seen_directions_are_collective_motions(issue):
    P, b = issue
    w = pb.weak_directions(b, P, k=6)
    assert np.all(w["sd_over_S"].iloc[:4] > 0.9999)       # four at the prior's σ
    assert w["weak_five_share"].iloc[:4].min() > 0.9999   # in shift, rotation, scale, shear
    assert w["best"].iloc[4] == "bend X" and w["sd_over_S"].iloc[4] > 0.95
    assert w["sd_over_S"].iloc[5] < 0.5                   # the rest the pixels see


def test_report_design_table_is_what_the_code_computes():
    rows = _design_rows()
    assert len(rows) == len(study.DESIGNS)
    for i in (0, *study.CHECKED):
        d = study.DESIGNS[i]
        b, P = study.bound_of(d)
        cells = rows[d.label]
        assert float(cells[4]) == round(b.rms_mm, 4)
        assert float(cells[6]) == round(b.floor_rms_mm, 4)
        assert int(cells[7]) == b.null_dim == 3
        assert float(cells[8]) == round(pb.min_gap_px(P), 1)
        assert cells[9] == ("yes" if b.rms_mm <= study.TARGET_MM else "no")
    # the two checked designs reach the target with no rod hiding another; the issue's not
    assert rows[study.DESIGNS[0].label][9] == "no"
    for i in study.CHECKED:
        cells = rows[study.DESIGNS[i].label]
        assert cells[9] == "yes" and float(cells[8]) >= 10.0


def test_report_monte_carlo_attains_the_bound():
    """The committed Monte Carlo: RMS / bound within 2 SE of 1 in every row, and the
    checked designs' RMS below the target (the rotated design's by more than 2 SE)."""
    text = REPORT.read_text()
    mc = re.findall(r"^\| (.+?) \| (S=s|auto) \| (\d+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| "
                    r"([\d.]+) \| ([\d.]+) \| ([\d.]+) \|$", text, re.M)
    assert len(mc) == 2 + len(study.CHECKED)
    for label, arm, _n, rms, se, _fit, _bound, ratio, rse in mc:
        assert abs(float(ratio) - 1) < 2 * float(rse) + 1e-3, (label, arm)
        if label != study.DESIGNS[0].label:
            assert float(rms) < study.TARGET_MM
        if label == study.DESIGNS[study.CHECKED[0]].label:
            assert float(rms) + 2 * float(se) < study.TARGET_MM


@pytest.mark.slow
def test_monte_carlo_matches_the_bound_statistically(issue):
    """30 trials of the issue's design told S = s: RMS / bound within 3 SE of 1 (SE from
    the trials' spread; the estimator is the posterior mode of a model linear to ~1e-6,
    which attains the Bayesian bound)."""
    P, b = issue
    mc = study.monte_carlo(study.DESIGNS[0], trials=30, seed=4242, arms=("S=s",))
    r = study.mc_summary(mc, b.rms_mm).iloc[0]
    assert abs(r["ratio"] - 1) < 3 * r["ratio_se"]
