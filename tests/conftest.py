"""Shared fixtures and plugins. Rendering tests are marked ``render``; long ones ``slow``.

``make test`` / ``make test-fast`` run the suite in two processes (pytest-xdist, ``-n 2
--dist loadgroup``, the longest work first; the tests of a module that share a
module-scoped fixture stay in one process, so it is built once: ``tests/scheduling.py``);
a plain ``pytest tests/test_x.py`` runs in one. Session-wide state that a
report needs is handed from the workers to the controller (``tests/bad_input_summary.py``).
"""

import os
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from sim.mitsuba_env import LLVM_LIBRARY
from tests.bad_input_summary import SummaryPlugin
from tests.scheduling import SchedulingPlugin

os.environ.setdefault("DRJIT_LIBLLVM_PATH", LLVM_LIBRARY)

# derandomize: the same examples on every run and machine, so a red CI is a change of the
# code, not of the draw (exploring with fresh examples: HYPOTHESIS_PROFILE=explore)
settings.register_profile(
    "ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow],
    derandomize=True, database=None,
)
settings.register_profile(
    "explore", max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_configure(config):
    """The bad-input table's summary, printed by the process that reports (also under xdist);
    the order the two test processes take the work in."""
    config.pluginmanager.register(SummaryPlugin(), "bad-input-table-summary")
    config.pluginmanager.register(SchedulingPlugin(), "linescan-scheduling")


@pytest.fixture
def rng():
    """A seeded generator: every stochastic test is repeatable."""
    return np.random.default_rng(20220621)


@pytest.fixture(scope="session")
def render_variant():
    """The Mitsuba variant render tests run on: ``$LINESCAN_TEST_VARIANT`` if set (e.g.
    ``scalar_rgb``, ``cuda_ad_rgb``), else the one :func:`sim.mitsuba_env.choose_variant`
    picks on this machine. Tests compare against it instead of assuming ``llvm_ad_rgb``."""
    from sim.mitsuba_env import choose_variant
    return choose_variant(os.environ.get("LINESCAN_TEST_VARIANT") or None)


@pytest.fixture(autouse=True)
def mitsuba_variant_kept():
    """A test that switches Mitsuba's process-wide variant switches it back. A variant left
    switched is inherited by every later render in that test process: ``scalar_rgb`` left
    by a BSDF test made the next render tests run ~100× slower than on LLVM (and on
    another variant than they meant to)."""
    mi = sys.modules.get("mitsuba")
    before = mi.variant() if mi is not None else None
    yield
    mi = sys.modules.get("mitsuba")
    after = mi.variant() if mi is not None else None
    chosen = os.environ.get("LINESCAN_TEST_VARIANT")     # render_variant's, on purpose
    if before is not None and after != before and after != chosen:
        mi.set_variant(before)
        pytest.fail(f"the test left Mitsuba on the {after} variant (it was {before}); "
                    "switch it back in the fixture that switched it")
