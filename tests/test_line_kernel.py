"""The glossy bias model's compiled pieces equal the code they stand in for, bit for bit.

* :func:`calib.line_kernel.line_spots` against :func:`calib.detect.detect_line` on the
  predicted lines of the bias reference (matte and glossy) and on noisy lines; its pieces
  (:mod:`calib.filters_1d`) against scipy (``correlate1d`` with signed zeros,
  ``median_filter``, the mask's moments) and :func:`calib.detect.subtract_background`;
* :mod:`calib.rod_bias` with the compiled detector (``LINE_KERNEL``) against the detector
  itself, on glossy finishes and random rows of rods;
* :mod:`calib.rod_alignment`'s ``affine_alignments`` and ``shift_alignment`` against
  their Python forms (as they were written before), ``polyfit1`` against ``np.polyfit``;
* :func:`calib.microfacet.ggx_lobe` against ``ggx_d`` and ``smith_g1``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from calib import line_kernel as lk
from calib.detect import detect_line, subtract_background
from calib.detector_params import DEFAULT_DETECTOR as P
from calib.filters_1d import correlate, mask_moments, median_filter
from calib.microfacet import ggx_d, ggx_lobe, smith_g1
from calib.model import TABLE1
from calib.numba_cache import readonly
from calib.rod_alignment import affine_alignments, align_in_order, polyfit1, shift_alignment
from calib.rod_bias import CROP_MARGIN_PX, predict_profile
from calib.rod_matching import group_px_for
from tests.bias_reference import (
    assert_switch_changes_nothing,
    illuminations,
    images,
    scattered_rows,
)


def test_the_pieces_equal_scipy():
    # the pieces are called with the array flags the compiled detector passes them
    # (read-only where its arguments are), so that they load its compiled specialisations
    # instead of compiling new ones (only correlate's plain bool is new: the kernel passes
    # literals); the flags change no value
    rng = np.random.default_rng(7)
    for t in range(200):
        n, h = int(rng.integers(1, 300)), int(rng.integers(1, 60))
        x = rng.normal(size=n) * (rng.random(n) < rng.choice([0.0, 0.05, 0.5, 1.0]))
        if t % 3 == 0:
            x[rng.random(n) < 0.3] = -0.0             # signed zeros: the sparse sums
        d = np.arange(-h, h + 1.0)
        for fw in (np.ones(2 * h + 1), d, d * d, lk.GAUSS_WEIGHTS, rng.normal(size=2 * h)):
            for nearest in (False, True):
                a = correlate(x, readonly(fw), nearest)
                b = ndimage.correlate1d(x, fw, mode="nearest" if nearest else "constant")
                np.testing.assert_array_equal(a, b)
                np.testing.assert_array_equal(np.signbit(a), np.signbit(b))
        w = (rng.random(n) < rng.random()).astype(float)
        for k, fw in zip(mask_moments(w, h), (np.ones(2 * h + 1), d, d * d)):
            ref = ndimage.correlate1d(w, fw, mode="constant")
            np.testing.assert_array_equal(k, ref)
            np.testing.assert_array_equal(np.signbit(k), np.signbit(ref))
        p = np.round(rng.random(n) * (rng.random(n) < 0.5), int(rng.integers(1, 4)))
        np.testing.assert_array_equal(median_filter(readonly(p), 2 * h + 1),
                                      ndimage.median_filter(p, size=2 * h + 1, mode="nearest"))
        if n >= 3:
            r, sigma = lk.background(readonly(p), 50)
            r0, _, sigma0 = subtract_background(p)
            assert sigma == sigma0
            np.testing.assert_array_equal(r, r0)


def test_the_interpolations_equal_numpy():
    # filters_1d.interp and interp_int against np.interp, bit for bit: repeated nodes,
    # points on nodes, before the first and past the last
    from calib.filters_1d import interp, interp_int
    rng = np.random.default_rng(11)
    for _ in range(300):
        n = int(rng.integers(1, 80))
        xp = np.sort(rng.choice(np.arange(n, dtype=float), int(rng.integers(1, n + 1)),
                                replace=False))
        fp = rng.normal(size=xp.size) * 10.0
        np.testing.assert_array_equal(interp_int(n, xp, fp), np.interp(np.arange(n), xp, fp))
        k = int(rng.integers(1, 12))
        xq = np.sort(np.round(rng.uniform(-5, 25, k), int(rng.integers(0, 2))))  # ties too
        fq = rng.normal(size=k)
        x = np.r_[rng.uniform(-10, 30, 40), xq]
        np.testing.assert_array_equal(interp(x, readonly(xq), readonly(fq)),
                                      np.interp(x, xq, fq))     # the detector's flags


def _predicted_lines():
    # (line, group_u, group_px) of every image of the bias reference, as rod_bias crops it
    for ill in illuminations().values():
        for X, Y in images():
            for cam in TABLE1:
                lo, prof = predict_profile(cam, X, Y, ill)
                a = max(lo - CROP_MARGIN_PX, 0)
                b = min(lo + prof.size + CROP_MARGIN_PX, cam.width_px)
                if prof.size == 0 or a >= b:
                    continue
                line = np.zeros(b - a)
                i0, i1 = max(lo, a), min(lo + prof.size, b)
                line[i0 - a:i1 - a] = prof[i0 - lo:i1 - lo]
                g = group_px_for(cam, X, Y, ill.rod_diameter_mm)
                yield line, *((np.zeros(1), np.full(1, float(g))) if np.ndim(g) == 0
                              else (g[0] - a, g[1]))


def _same_as_detect_line(line, gu, gv):
    spots = lk.line_spots(line, gu, gv, P)
    if spots is None:
        return False
    pk = detect_line(line, None, "centroid", group_px=(gu, gv), params=P)
    for col in ("u_px", "ambiguous", "window_lo", "window_hi"):
        np.testing.assert_array_equal(getattr(spots, col), pk[col].to_numpy())
    return True


def test_line_spots_equals_detect_line_on_predicted_lines():
    done = [_same_as_detect_line(*c) for c in _predicted_lines()]
    assert len(done) >= 200 and all(done)


def test_line_spots_equals_detect_line_on_noisy_lines():
    # spots of 1-12 px sigma on a sloped background with read noise: many more maxima,
    # merged, close and edge spots; the kernel declines only unsorted or wide spots
    rng = np.random.default_rng(3)
    done = []
    for _ in range(150):
        W = int(rng.integers(40, 600))
        x = np.arange(W)
        line = rng.uniform(0, 5) + rng.uniform(-0.01, 0.01) * x
        for c in rng.uniform(-5, W + 5, int(rng.integers(0, 9))):
            line += rng.uniform(5, 200) * np.exp(-0.5 * ((x - c) / rng.uniform(1, 12)) ** 2)
        line += rng.normal(0, rng.choice([0.0, 0.3, 2.0]), W)
        gu = np.sort(rng.uniform(0, W, int(rng.integers(1, 6))))
        done.append(_same_as_detect_line(line, gu, rng.uniform(0, 25, gu.size)))
    assert sum(done) > 0.8 * len(done)


@pytest.mark.parametrize("finish", ["metal0.2", "plastic0.4"])
def test_the_compiled_detector_equals_the_detector(monkeypatch, finish):
    # rod_bias's fast path with the compiled detector (LINE_KERNEL) against detect_profile
    # itself, on random rows of 1-9 rods (close, merged, occluded and off-sensor rods)
    X, Y, label = scattered_rows(images()[:7], 16, 40)
    ill = illuminations()[finish]
    for fast in assert_switch_changes_nothing(monkeypatch, "LINE_KERNEL", X, Y, label, ill):
        assert np.isfinite(fast.u_detected_px).sum() > 0.5 * len(X)


@pytest.mark.parametrize("finish", ["metal0.2", "plastic0.4"])
def test_the_affine_shortcut_changes_nothing_on_the_model(monkeypatch, finish):
    # calib.rod_matching skips the shift-and-scale search where the shift's pairs are
    # unrivalled: the model's detector on random rows of 1-9 rods, with it and without
    import calib.rod_matching as rm
    X, Y, label = scattered_rows(images()[:7], 17, 40)
    assert_switch_changes_nothing(monkeypatch, "AFFINE_SHORTCUT", X, Y, label,
                                  illuminations()[finish], module=rm)


def test_the_affine_shortcut_changes_nothing_on_noisy_peaks(monkeypatch):
    # match_arrays with the shortcut and without, on as many peaks as rods: scattered about
    # shifted and scaled predictions, and on even rows with offsets of either sign near the
    # gate (half the spacing), where the shift's pairs are the identity but another
    # assignment comes close (the shortcut must then decline): the same columns
    import calib.rod_matching as rm
    from calib.rod_alignment import shift_alignment, unrivalled
    from calib.rod_matching import match_arrays
    rng = np.random.default_rng(18)
    taken = declined = 0
    for t in range(600):
        n = int(rng.integers(1, 10)) if t % 2 else int(rng.integers(3, 8))
        if t % 2:
            pred = np.sort(rng.uniform(100, 1900, n)) if t % 3 else \
                100 + np.cumsum(rng.uniform(4, 40, n))
            u = (1 + rng.uniform(-0.02, 0.02)) * pred + rng.uniform(-3, 3) \
                + rng.normal(0, rng.choice([0.1, 1.0, 4.0]), n)
        else:
            s = rng.uniform(6, 20)
            pred = 300 + s * np.arange(n)
            u = pred + rng.uniform(-2, 2) + rng.choice([-1, 1], n) * rng.uniform(0.3, 0.98) * s / 2
        u = np.sort(u)
        arr = {"u_px": u, "amplitude": np.ones(n), "width_px": np.full(n, 3.0),
               "saturated": np.zeros(n, bool), "ambiguous": np.zeros(n, bool),
               "window_lo": np.floor(u) - 1, "window_hi": np.ceil(u) + 1}
        got = []
        for flag in (True, False):
            monkeypatch.setattr(rm, "AFFINE_SHORTCUT", flag)
            got.append(match_arrays(arr, n, pred, width_px=2048))
        for k in got[0][0]:
            np.testing.assert_array_equal(got[0][0][k], got[1][0][k], err_msg=f"{t} {k}")
        np.testing.assert_array_equal(got[0][2], got[1][2])
        assert got[0][3] == got[1][3]
        gate = max(0.5 * float(np.diff(pred).min()), 3.0) if n > 1 else 50.0
        pairs, _ = shift_alignment(u, pred, gate)
        identity = len(pairs) == n and all(i == j for i, j in pairs)
        ok = unrivalled(u, pred, pairs, gate, P)
        taken += ok
        declined += identity and not ok
    assert taken > 100 and declined > 25          # both branches exercised


def _affine_python(pu, qu, gate, params):
    # calib.rod_alignment.affine_alignments as it was written in Python (before numba)
    def fit(pairs):
        i, j = (np.array(v) for v in zip(*pairs))
        p, q = pu[i], qu[j]
        if len(pairs) < 2 or np.ptp(q) <= 0:
            return float(np.mean(p - q)), 1.0
        b, a = np.polyfit(q, p, 1)
        return float(a), float(b)

    if pu.size == 0 or qu.size == 0:
        return []
    i, j = np.meshgrid(np.arange(pu.size), np.arange(qu.size), indexing="ij")
    a1 = (pu[:, None] - qu[None, :]).ravel()
    hyp = [np.c_[a1, np.ones_like(a1)]]
    if pu.size > 1 and qu.size > 1:
        i, j = i.ravel(), j.ravel()
        k, m = np.triu_indices(i.size, 1)
        ok = (i[m] > i[k]) & (j[m] > j[k])
        k, m = k[ok], m[ok]
        with np.errstate(divide="ignore", invalid="ignore"):
            b = (pu[i[m]] - pu[i[k]]) / (qu[j[m]] - qu[j[k]])
            hyp.append(np.c_[pu[i[k]] - b * qu[j[k]], b])
    hyp = np.concatenate(hyp)
    mid = 0.5 * (qu[0] + qu[-1])
    with np.errstate(invalid="ignore"):
        ok = ((np.abs(hyp[:, 1] - 1) <= params.match_max_scale)
              & (np.abs(hyp[:, 0] + (hyp[:, 1] - 1) * mid) <= params.match_max_shift_px))
    hyp = hyp[ok]
    if not len(hyp):
        return []
    r = np.abs(pu[None, :, None] - hyp[:, None, 0:1] - hyp[:, None, 1:2] * qu[None, None, :])
    score = np.minimum(r.min(axis=2), gate).__pow__(2).sum(axis=1)
    seen, out = set(), []
    for h in np.argsort(score, kind="stable")[:params.match_candidates]:
        a, b = hyp[h]
        pairs = None
        for _ in range(5):
            new = align_in_order(pu, a + b * qu, gate)
            if new == pairs or not new:
                break
            pairs = new
            a, b = fit(pairs)
        if (not pairs or abs(b - 1) > params.match_max_scale
                or abs(a + (b - 1) * mid) > params.match_max_shift_px):
            continue
        if tuple(pairs) not in seen:
            seen.add(tuple(pairs))
            cost = float(np.sum(np.square([pu[i] - a - b * qu[j] for i, j in pairs])))
            out.append((cost + gate * gate * (pu.size + qu.size - 2 * len(pairs)), pairs, a, b))
    return sorted(out, key=lambda c: c[0])


def _shift_python(pu, qu, gate):
    pairs, shift = [], 0.0
    for _ in range(5):
        new = align_in_order(pu, qu, gate, shift)
        if new == pairs:
            break
        pairs = new
        if pairs:
            shift = float(np.median([pu[i] - qu[j] for i, j in pairs]))
    return pairs, shift


def test_the_compiled_alignments_equal_the_python_ones():
    # spots near a shifted, stretched pattern of rods, extra spots, missing rods, rods at
    # equal predictions, on a coarse grid (ties) and more than a pairwise block of spots
    rng = np.random.default_rng(18)
    for t in range(600):
        n, m = int(rng.integers(1, 10)), int(rng.integers(1, 12))
        q = np.sort(rng.uniform(0, 2000, n))
        if t % 5 == 0 and n > 2:
            q[1] = q[2]
        keep = rng.random(n) < 0.8
        pu = np.sort(np.concatenate([
            q[keep] * rng.uniform(0.95, 1.05) + rng.normal(0, 3, keep.sum())
            + rng.uniform(-40, 40), rng.uniform(0, 2000, max(m - keep.sum(), 0))]))
        if t % 4 == 0:
            pu, q = np.round(pu), np.round(q)
        gate = float(rng.uniform(3, 50))
        assert affine_alignments(pu, q, gate, P) == _affine_python(pu, q, gate, P), t
        assert shift_alignment(pu, q, gate) == _shift_python(pu, q, gate), t
    pu, q = np.sort(rng.uniform(0, 2000, 140)), np.sort(rng.uniform(0, 2000, 3))
    assert affine_alignments(pu, q, 10.0, P) == _affine_python(pu, q, 10.0, P)


def test_polyfit1_equals_numpy():
    rng = np.random.default_rng(0)
    for t in range(3000):
        x = np.sort(rng.uniform(-100, 3000, int(rng.integers(2, 12))))
        x = np.round(x) if t % 7 == 0 else x
        y = x * rng.uniform(0.9, 1.1) + rng.normal(0, 2, x.size) + rng.uniform(-50, 50)
        np.testing.assert_array_equal(polyfit1(x, y), np.polyfit(x, y, 1))


def test_the_compiled_lobe_equals_ggx_and_smith():
    rng = np.random.default_rng(1)
    for a in (0.05, 0.2, 0.4, 1.0):
        nl, nv = (np.clip(rng.uniform(-0.2, 1.2, 5000), 1e-12, 1.0) for _ in range(2))
        nh = rng.uniform(-0.3, 1.2, 5000)
        nh[:4] = [0.0, 1e-13, 1.0, -0.0]
        want = ggx_d(nh, a) * smith_g1(nl, a) * smith_g1(nv, a) / (4.0 * nl * nv)
        # read-only inputs, as brdf passes them (one specialisation)
        got = ggx_lobe(readonly(nl), readonly(nv), readonly(nh), a)
        np.testing.assert_array_equal(got, want)
