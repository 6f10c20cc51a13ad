"""reproduce's parent compiles the numba kernels before it forks its workers
(experiments.trial_pool.compile_kernels): it must not start Dr.Jit (whose threads do not
survive a fork) and must leave every kernel a trial runs compiled in the parent, once (the
compiled detector compiled by its helper process and loaded from numba's cache), and not the
parallel triangulation kernel, which only the helper runs."""

import os
import subprocess
import sys

import pytest

CODE = """
import sys
from experiments import trial_pool
trial_pool.compile_kernels()
from calib import (horner, lens, line_kernel, microfacet, pixel_response, projection,
                   rod_alignment, rod_radiance, spot_rule, triangulate)
from sim import noise, normal_draws
assert "drjit" not in sys.modules and "mitsuba" not in sys.modules
for f in (projection._project_eq7, projection.residuals_eq7, projection.jacobian_eq7,
          projection._project_poly, lens._invert_all, horner.bisect, triangulate._kernel_serial,
          rod_radiance._lit_terms, rod_radiance._weights, pixel_response._taps_kernel,
          spot_rule._images, rod_alignment._align_kernel,
          rod_alignment._shift_kernel, rod_alignment._scored_hypotheses,
          rod_alignment._align_each, line_kernel._spots, microfacet.ggx_lobe,
          rod_radiance._half_cosines, normal_draws._fill, noise._adc):
    assert len(f.signatures) == 1, (f, f.signatures)
assert not triangulate._kernel_parallel.signatures      # no numba thread pool before the fork
print("ok")
"""


@pytest.mark.slow   # a fresh process: imports, numba's cache (or a compile), six arms
def test_compile_kernels_compiles_here_and_starts_no_renderer():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True,
                         env=dict(os.environ), timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"
