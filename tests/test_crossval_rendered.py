"""crossval on rendered 10 mm rods, uncorrected and corrected (experiments/crossval_rendered.py)."""

import pytest

from experiments.crossval_rendered import run_seed


@pytest.mark.slow
@pytest.mark.render
@pytest.mark.parametrize("seed", [1, 2])
def test_rendered_thick_rods_are_flagged_and_the_correction_removes_most_of_it(tmp_path, seed):
    """Render seeds 1 and 2 (256 spp, default zigzag), 2 folds, σ̂ pooled (F test).

    Measured over seeds 1-10 (reports/crossval_rendered.md): uncorrected flagged in 9 of
    the 9 with a verdict, χ² 50-99 for dof 16. Corrected: χ² 8.9-32.6, at most 0.45 × the
    uncorrected one, 1 of 9 flagged (seed 1, p = 0.02)."""
    (_, raw), (_, corr) = run_seed(seed, tmp_path, None)
    assert not raw["consistent"] and raw["dof"] == 16
    assert corr["correct_bias"] and corr["chi2"] < 0.6 * raw["chi2"]
