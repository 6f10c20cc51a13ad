"""Aligning sorted spots to sorted predicted rods: in order, and under a shift and a scale.

SYNOPSIS::

    from calib.rod_alignment import align_in_order, affine_alignments
    pairs = align_in_order(pu, qu, gate_px, shift_px)     # [(peak, rod), ...] in order
    alts = affine_alignments(pu, qu, gate_px, params)     # best first: (cost, pairs, a, b)

A design camera that is off by its tolerances (``[tolerances]``, ``docs/rig.md``) moves the
image of the target's rods, which are collinear and equally spaced, mostly by a common
shift and a stretch of the predicted pattern (``u ≈ a + b u_pred``; the rendered default
rig at the typical camera tolerances: shifts up to 42 px, |b − 1| up to 8 %, affine
residual ≤ 0.5 px). :func:`affine_alignments` searches that (a, b) before it chooses which
rods are missing; ``docs/detection.md`` ("Matching spots to rods") states the rule.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .detector_params import DetectorParams
from .numba_cache import readonly

__all__ = ["align_in_order", "affine_alignments"]


@numba.njit(cache=True)
def _isclose(a, b):
    # math.isclose(a, b, abs_tol=1e-9), as CPython computes it (rel_tol 1e-9)
    if a == b:
        return True
    if math.isinf(a) or math.isinf(b):
        return False
    diff = abs(b - a)
    return diff <= abs(1e-9 * b) or diff <= abs(1e-9 * a) or diff <= 1e-9


@numba.njit(cache=True)
def _align_kernel(pu, qu, gate, shift):
    # the table and the trace back of align_in_order; pairs (k, 2) in reverse order
    m, n = pu.size, qu.size
    skip = gate * gate
    D = np.zeros((m + 1, n + 1))
    for i in range(m + 1):
        D[i, 0] = i * skip
    for j in range(n + 1):
        D[0, j] = j * skip
    for i in range(1, m + 1):
        for j in range(1, n + 1):
            d = pu[i - 1] - qu[j - 1] - shift
            up, left = D[i - 1, j], D[i, j - 1]
            best = (left if left < up else up) + skip
            diag = D[i - 1, j - 1] + d * d
            D[i, j] = (diag if diag < best else best) if abs(d) <= gate else best
    pairs = np.empty((min(m, n), 2), np.int64)
    k, i, j = 0, m, n
    while i > 0 and j > 0:
        d = pu[i - 1] - qu[j - 1] - shift
        if abs(d) <= gate and _isclose(D[i, j], D[i - 1, j - 1] + d * d):
            pairs[k, 0], pairs[k, 1] = i - 1, j - 1
            k += 1
            i, j = i - 1, j - 1
        elif _isclose(D[i, j], D[i - 1, j] + skip):
            i -= 1
        else:
            j -= 1
    return pairs[:k]


def align_in_order(pu, qu, gate, shift=0.0):
    """Order-preserving alignment of sorted peaks to sorted predictions, with gaps.

    Parameters
    ----------
    pu : ndarray, shape (m,)
        Detected spot centres, increasing, px.
    qu : ndarray, shape (n,)
        Predicted rod centres, increasing, px.
    gate : float
        Largest accepted |p − q − shift|, px; skipping a peak or a rod costs gate².
    shift : float
        Common shift added to the predictions, px.

    Returns
    -------
    list of (int, int)
        (peak index, prediction index) pairs, increasing; a match costs (p − q − shift)².
        (Dynamic programming over the m × n table, compiled: numba, the same operations
        as the Python form it replaced, ``tests/test_bias_speed.py``.)
    """
    pairs = _align_kernel(readonly(np.ascontiguousarray(pu, dtype=float)),
                          readonly(np.ascontiguousarray(qu, dtype=float)), float(gate),
                          float(shift))
    return [(int(i), int(j)) for i, j in pairs[::-1]]


def _fit(pu, qu, pairs):
    # least-squares u = a + b q over the pairs (b = 1 with fewer than two)
    i, j = (np.array(v) for v in zip(*pairs))
    p, q = pu[i], qu[j]
    if len(pairs) < 2 or np.ptp(q) <= 0:
        return float(np.mean(p - q)), 1.0
    b, a = np.polyfit(q, p, 1)
    return float(a), float(b)


def _cost(pu, qu, pairs, a, b, gate):
    # matched: squared residual; each peak or rod left over: gate²
    r = [pu[i] - a - b * qu[j] for i, j in pairs]
    return float(np.sum(np.square(r))) + gate * gate * (pu.size + qu.size - 2 * len(pairs))


def _hypotheses(pu, qu, params):
    # (a, b) through every one-anchor (b = 1) and two-anchor pairing within the bounds
    i, j = np.meshgrid(np.arange(pu.size), np.arange(qu.size), indexing="ij")
    a1 = (pu[:, None] - qu[None, :]).ravel()
    hyp = [np.c_[a1, np.ones_like(a1)]]
    if pu.size > 1 and qu.size > 1:
        i, j = i.ravel(), j.ravel()
        k, l = np.triu_indices(i.size, 1)
        ok = (i[l] > i[k]) & (j[l] > j[k])
        k, l = k[ok], l[ok]
        b = (pu[i[l]] - pu[i[k]]) / (qu[j[l]] - qu[j[k]])
        hyp.append(np.c_[pu[i[k]] - b * qu[j[k]], b])
    hyp = np.concatenate(hyp)
    mid = 0.5 * (qu[0] + qu[-1])
    ok = ((np.abs(hyp[:, 1] - 1) <= params.match_max_scale)
          & (np.abs(hyp[:, 0] + (hyp[:, 1] - 1) * mid) <= params.match_max_shift_px))
    return hyp[ok], mid


def affine_alignments(pu, qu, gate, params: DetectorParams):
    """Distinct in-order assignments of peaks to predictions under ``u = a + b q``, best first.

    Every pairing of one or two peaks with one or two predictions proposes (a, b)
    within ``params.match_max_shift_px`` (at the pattern's middle) and
    ``params.match_max_scale``; the ``params.match_candidates`` best by a nearest-rod score
    are refined: :func:`align_in_order` under the transform, least-squares (a, b) on its
    pairs, repeated (up to 5 times) until the pairs stop changing.

    Parameters
    ----------
    pu, qu : ndarray, shapes (m,), (n,)
        Sorted peaks and predictions, px.
    gate : float
        As :func:`align_in_order`, px.
    params : DetectorParams

    Returns
    -------
    list of (cost px², pairs, a px, b)
        One entry per distinct assignment, by increasing cost: Σ residual² + gate² per
        peak or rod left over. Empty when no (a, b) is within the bounds.
    """
    if pu.size == 0 or qu.size == 0:
        return []
    hyp, mid = _hypotheses(pu, qu, params)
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
            a, b = _fit(pu, qu, pairs)
        if (not pairs or abs(b - 1) > params.match_max_scale
                or abs(a + (b - 1) * mid) > params.match_max_shift_px):
            continue
        key = tuple(pairs)
        if key not in seen:
            seen.add(key)
            out.append((_cost(pu, qu, pairs, a, b, gate), pairs, a, b))
    return sorted(out, key=lambda c: c[0])
