"""The bias model's surface samples and pixel taps, compiled, against the numpy code they
replaced (digests of every output bit: tests/surface_reference.py), and scipy's erf as the
kernels call it (calib.special_kernels)."""

import json

import numba
import numpy as np
import pytest
from scipy import special

from calib.special_kernels import ERF_ONE_AT, erf
from tests.surface_reference import REFERENCE, compute


@pytest.fixture(scope="module")
def now():
    return compute()


def test_surface_samples_and_taps_keep_every_bit_of_the_numpy_code(now):
    ref = json.loads(REFERENCE.read_text())
    assert set(now) == set(ref)
    changed = sorted(k for k in ref if now[k] != ref[k])
    assert not changed, f"{len(changed)} of {len(ref)} outputs changed: {changed[:8]}"


@numba.njit
def _erf_loop(x, out):
    for i in range(x.size):
        out[i] = erf(x[i])


def test_the_kernels_erf_is_scipys_bit_for_bit():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-8.0, 8.0, 10**6), rng.normal(0.0, 1e-3, 10**5),
                        10.0 ** rng.uniform(-320, 3, 10**5) * rng.choice([-1, 1], 10**5),
                        [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -5e-324, 1.0, -1.0]])
    out = np.empty_like(x)
    _erf_loop(x, out)
    ref = special.erf(x)
    assert np.array_equal(out, ref, equal_nan=True)
    assert np.array_equal(np.signbit(out), np.signbit(ref))


def test_scipys_erf_is_exactly_one_from_ERF_ONE_AT_on():
    # the taps kernel writes +-1 there without calling erf (calib.rod_radiance)
    assert ERF_ONE_AT == 6.0
    x = ERF_ONE_AT + np.concatenate([[0.0], rng_abs(10**6)])
    assert (special.erf(x) == 1.0).all() and (special.erf(-x) == -1.0).all()
    assert special.erf(np.nextafter(5.9, 0.0)) < 1.0     # and not much earlier: a bound


def rng_abs(n):
    r = np.random.default_rng(1)
    return np.concatenate([r.uniform(0.0, 1e-6, n // 4), r.uniform(0.0, 10.0, n // 4),
                           10.0 ** r.uniform(1, 300, n // 2)])
