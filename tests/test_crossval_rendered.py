"""crossval on rendered 10 mm rods, uncorrected and corrected (experiments/crossval_rendered.py)."""

import pytest

from experiments.crossval_rendered import run_seed


@pytest.mark.slow
@pytest.mark.render
@pytest.mark.parametrize("seed", [1, 2])
def test_rendered_thick_rods_are_flagged_and_the_correction_removes_most_of_it(tmp_path, seed):
    """Render seeds 1 and 2 (256 spp, the default rig: its planned layout; the zigzag is
    scenes/zigzag.toml), 2 folds, σ̂ pooled (F test).

    Measured over seeds 1-10 (reports/crossval_rendered.md): uncorrected flagged in 10 of
    10, χ² 33-119 for dof 16 (seeds 1, 2: 33.2, 78.8). Corrected: χ² 6.5-34.0, at most
    0.44 × the uncorrected one (seed 7), 1 of 10 flagged (seed 5, p = 0.015)."""
    (_, raw), (_, corr) = run_seed(seed, tmp_path, None)
    assert not raw["consistent"] and raw["dof"] == 16
    assert corr["correct_bias"] and corr["chi2"] < 0.6 * raw["chi2"]
