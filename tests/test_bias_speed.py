"""The fast paths of the bias model and of the corrected calibration equal the slow ones.

* ``tests/data/bias_reference.npz`` holds the outputs of :func:`calib.rod_bias.predict_image`
  (matte, metal and plastic at GGX 0.2 and 0.4; every 8-rod placement and lone rods, both
  cameras) and of three corrected calibrations, saved from the code *before* the bias pass
  was batched (``tests/bias_reference.py``). Today's code must give them again.
* :func:`calib.rod_bias.predict_images` (many images in one call) equals
  :func:`calib.rod_bias.predict_image` per image, in any order of the rods.
* The pixel kernel's shared-edge taps equal :func:`calib.pixel_response.pixel_kernel`.
* The predicted stop of the loop returns the same model as the measured one.
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.model import TABLE1
from calib.pixel_response import pixel_kernel, pixel_taps
from calib.rod_bias import predict_image, predict_images
from tests.bias_reference import (
    REFERENCE,
    assert_switch_changes_nothing,
    compute,
    corrected_observations,
    illuminations,
    images,
    scattered_rows,
)


@pytest.fixture(scope="module")
def now():
    return compute()


@pytest.fixture(scope="module")
def ref():
    with np.load(REFERENCE) as d:
        return {k: d[k] for k in d.files}


def test_the_bias_model_gives_the_saved_outputs(now, ref):
    model = [k for k in ref if not k.startswith("corrected/")]
    assert len(model) == 2 * (22 + 4 * 10)
    for k in model:
        # u_axis, u_detected, found, ambiguous of every rod: the same bits (NaN: no spot)
        np.testing.assert_array_equal(now[k], ref[k], err_msg=k)


@pytest.mark.parametrize("method", ["wang2022", "ma2014", "wang2022p"])
def test_the_corrected_calibration_gives_the_saved_parameters(now, ref, method):
    for part in ("params", "cov"):
        k = f"corrected/{method}/{part}"
        np.testing.assert_array_equal(now[k], ref[k], err_msg=k)
    loop, was = now[f"corrected/{method}/loop"], ref[f"corrected/{method}/loop"]
    # iterations, bias RMS and max, the measured changes; a predicted stop skips the last
    # (the check that confirmed convergence) and nothing else
    assert len(was) - 1 <= len(loop) <= len(was)
    np.testing.assert_array_equal(loop, was[:len(loop)])


@pytest.mark.parametrize("shuffle", [False, True])
@pytest.mark.parametrize("which", ["all", "placements"])
def test_many_images_in_one_call_equal_one_call_each(shuffle, which):
    # "placements": images of one size, whose occlusions are found in one call
    ims = images() if which == "all" else images()[:7]
    X = np.concatenate([x for x, _ in ims])
    Y = np.concatenate([y for _, y in ims])
    label = np.repeat(np.arange(len(ims)), [len(x) for x, _ in ims])
    order = np.random.default_rng(3).permutation(len(X)) if shuffle else np.arange(len(X))
    for name in ("matte",) if which == "all" else ("matte", "metal0.4"):   # glossy: slow
        ill = illuminations()[name]
        for cam in TABLE1:
            got = predict_images(cam, X[order], Y[order], label[order], ill)
            for i, (x, y) in enumerate(ims):
                one = predict_image(cam, x, y, ill)
                sel = np.flatnonzero(label[order] == i)
                sel = sel[np.argsort(order[sel])]          # back to the image's own order
                for a, b in zip(got, one):
                    np.testing.assert_array_equal(a[sel], b)


def test_shared_edge_taps_equal_the_pixel_kernel():
    rng = np.random.default_rng(7)
    v = np.concatenate([rng.uniform(-40, 2100, 4000), [0.5, 1.5, 1023.5, -0.5]])
    w = rng.uniform(0.1, 2.0, v.size)
    for sigma in (0.3, 0.8, 2.0):
        start, idx, vals = pixel_taps(v, w, sigma)
        direct = w[:, None] * pixel_kernel(idx - v[:, None], sigma)
        np.testing.assert_allclose(vals, direct, rtol=0, atol=1e-15)
        assert np.array_equal(start, idx[:, 0])


def test_predicted_stop_returns_the_model_of_the_measured_stop(monkeypatch):
    import calib.bias_correction as bc
    from calib.stereo import calibrate
    obs, ill = corrected_observations("ma2014")
    fast = calibrate(obs, "ma2014", correct_bias=True, rig=ill)
    kappa = bc.KAPPA
    monkeypatch.setattr(bc, "KAPPA", 0.0)                 # never predict: always measure
    slow = calibrate(obs, "ma2014", correct_bias=True, rig=ill)
    f, s = fast.fit_info["bias_correction"], slow.fit_info["bias_correction"]
    assert f["last_change_predicted"] and not s["last_change_predicted"]
    assert f["iterations"] == s["iterations"] and f["converged"] and s["converged"]
    # the check it skipped: below tol, and below the predicted bound's margin
    assert s["last_change_px"] < f["tol_px"] and f["last_change_px"] < kappa * f["tol_px"]
    for a, b in zip(fast.cameras, slow.cameras):
        np.testing.assert_array_equal(a.to_vector(), b.to_vector())
    for a, b in zip(fast.covariance, slow.covariance):
        np.testing.assert_array_equal(a, b)


def test_the_compiled_spot_rule_equals_the_python_rule(monkeypatch):
    # calib.spot_rule against the Python rule of calib.rod_bias (SPOT_KERNEL = False), bit
    # for bit: the reference's images and random rows of 1-9 rods (spacings 8-60 mm with
    # scatter: close, merged, occluded and off-sensor rods; the rule declines some images,
    # which then take the Python rule and the detector on both sides)
    X, Y, label = scattered_rows(images(), 1, 150)
    ill = illuminations()["matte"]
    for fast in assert_switch_changes_nothing(monkeypatch, "SPOT_KERNEL", X, Y, label, ill):
        assert np.isfinite(fast.u_detected_px).sum() > 0.8 * len(X)


def _align_in_order_python(pu, qu, gate, shift=0.0):
    # calib.rod_alignment.align_in_order as it was written in Python (before numba)
    import math
    m, n = pu.size, qu.size
    skip = gate * gate
    D = np.zeros((m + 1, n + 1))
    D[:, 0] = np.arange(m + 1) * skip
    D[0, :] = np.arange(n + 1) * skip
    for i in range(1, m + 1):
        for j in range(1, n + 1):
            d = pu[i - 1] - qu[j - 1] - shift
            best = min(D[i - 1, j], D[i, j - 1]) + skip
            D[i, j] = min(best, D[i - 1, j - 1] + d * d) if abs(d) <= gate else best
    pairs, i, j = [], m, n
    while i > 0 and j > 0:
        d = pu[i - 1] - qu[j - 1] - shift
        if abs(d) <= gate and math.isclose(D[i, j], D[i - 1, j - 1] + d * d, abs_tol=1e-9):
            pairs.append((i - 1, j - 1))
            i, j = i - 1, j - 1
        elif math.isclose(D[i, j], D[i - 1, j] + skip, abs_tol=1e-9):
            i -= 1
        else:
            j -= 1
    return pairs[::-1]


def test_the_compiled_alignment_equals_the_python_one():
    # random spots and rods, real-valued and on a coarse grid (exact ties between paths)
    from calib.rod_alignment import align_in_order
    rng = np.random.default_rng(5)
    for k in range(3000):
        m, n = int(rng.integers(0, 18)), int(rng.integers(0, 12))
        scale = 1.0 if k % 2 else 0.0
        pu = np.sort(rng.uniform(0, 400, m) * scale + rng.integers(0, 40, m) * 10.0)
        qu = np.sort(rng.uniform(0, 400, n) * scale + rng.integers(0, 40, n) * 10.0)
        gate, shift = float(rng.choice([3.0, 10.0, 25.0])), float(rng.normal(0, 5) * scale)
        assert align_in_order(pu, qu, gate, shift) == _align_in_order_python(pu, qu, gate, shift)
