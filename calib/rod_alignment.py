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
import warnings

import numba
import numpy as np

from .detector_params import DetectorParams
from .numba_cache import readonly
from .spot_rule import PAIRWISE_BLOCK, median_small, pairwise_sum

__all__ = ["align_in_order", "affine_alignments", "polyfit1", "shift_alignment", "unrivalled"]


@numba.njit(cache=True)
def _isclose(a, b):
    # math.isclose(a, b, abs_tol=1e-9), as CPython computes it (rel_tol 1e-9)
    if a == b:
        return True
    if math.isinf(a) or math.isinf(b):
        return False
    diff = abs(b - a)
    return diff <= abs(1e-9 * b) or diff <= abs(1e-9 * a) or diff <= 1e-9


def _writable(a):
    # _align_kernel's arguments are writable C arrays, not read-only ones as elsewhere
    # (calib.numba_cache.readonly): _align_each calls it on an array it computes, which
    # numba types as writable, so every caller passes that one type (one specialisation)
    return np.array(a, dtype=float, order="C")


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
    pairs = _align_kernel(_writable(pu), _writable(qu), float(gate), float(shift))
    return [tuple(p) for p in pairs[::-1].tolist()]


@numba.njit(cache=True)
def _shift_kernel(pu, qu, gate):
    # align_in_order refined for a common shift (the median of the pairs' offsets), until
    # the pairs repeat, at most 5 alignments; pairs (k, 2) increasing
    pairs = np.empty((0, 2), np.int64)
    shift = 0.0
    for _ in range(5):
        new = _align_kernel(pu, qu, gate, shift)[::-1]
        if new.shape[0] == pairs.shape[0] and np.all(new == pairs):
            break
        pairs = new
        if pairs.shape[0]:
            d = np.empty(pairs.shape[0])
            for k in range(pairs.shape[0]):
                d[k] = pu[pairs[k, 0]] - qu[pairs[k, 1]]
            shift = median_small(d)
    return pairs, shift


def shift_alignment(pu, qu, gate):
    """:func:`align_in_order` refined for a common shift: from shift 0, the pairs' median
    offset ``p - q`` (``np.median``) is the next shift, until the pairs repeat (at most 5
    alignments). Arguments as :func:`align_in_order` (``pu``, ``qu`` (m,), (n,), px).

    Returns
    -------
    (list of (int, int), float)
        The last pairs, increasing, and the shift they gave, px (0.0 with none).
    """
    pairs, shift = _shift_kernel(_writable(pu), _writable(qu), float(gate))
    return [tuple(p) for p in pairs.tolist()], float(shift)


def _fit(pu, qu, pairs):
    # least-squares u = a + b q over the pairs (b = 1 with fewer than two)
    i, j = np.array(pairs).T
    p, q = pu[i], qu[j]
    if len(pairs) < 2 or q.max() - q.min() <= 0:
        return float(np.mean(p - q)), 1.0
    b, a = polyfit1(q, p)
    return float(a), float(b)


def polyfit1(x, y):
    """``np.polyfit(x, y, 1)`` for float ``x``, ``y`` of shape (k,), k >= 2 (px), its
    operations without its argument checks (``numpy/lib/_polynomial_impl.py``): the
    Vandermonde matrix scaled by its columns' norms, ``lstsq`` with rcond ``k eps``, the
    scale undone; the same bits (``tests/test_line_kernel.py``). Returns ``[slope,
    intercept]``."""
    x, y = x + 0.0, y + 0.0
    lhs = np.empty((x.size, 2))
    lhs[:, 0], lhs[:, 1] = x, 1.0
    scale = np.sqrt((lhs * lhs).sum(axis=0))
    lhs /= scale
    c, _, rank, _ = np.linalg.lstsq(lhs, y, x.size * np.finfo(x.dtype).eps)
    if rank != 2:
        warnings.warn("Polyfit may be poorly conditioned", np.exceptions.RankWarning,
                      stacklevel=3)
    return c / scale


def _in_bounds(a, b, mid, params):
    # u = a + b q within the search's bounds: |b - 1| and the shift at the pattern's middle
    # ``mid`` (px)
    return not (abs(b - 1) > params.match_max_scale
                or abs(a + (b - 1) * mid) > params.match_max_shift_px)


def _cost(pu, qu, pairs, a, b, gate):
    # matched: squared residual; each peak or rod left over: gate²
    i, j = np.array(pairs).T
    r = pu[i] - a - b * qu[j]
    return float(np.sum(np.square(r))) + gate * gate * (pu.size + qu.size - 2 * len(pairs))


@numba.njit(cache=True, error_model="numpy")
def _scored_hypotheses(pu, qu, gate, max_scale, max_shift):
    # (a, b) through every one-anchor (b = 1) pairing (peak i, rod j), in row-major (i, j),
    # then every two-anchor one (i, j) < (i', j') with i' > i, j' > j, in the order of
    # np.triu_indices over the flat (i, j), within the bounds; and each one's nearest-rod
    # score: the sum over the peaks (numpy's pairwise order) of min(min_j |pu - a - b qu|,
    # gate)². Rows (H, 2) and (H,), H <= m n (1 + m n)
    m, n = pu.size, qu.size
    mid = 0.5 * (qu[0] + qu[-1])
    cap = m * n + (m * n * (m * n - 1)) // 2 if m > 1 and n > 1 else m * n
    hyp = np.empty((cap, 2))
    H = 0
    for i in range(m):
        for j in range(n):
            a = pu[i] - qu[j]
            if abs(1.0 - 1) <= max_scale and abs(a + (1.0 - 1) * mid) <= max_shift:
                hyp[H, 0], hyp[H, 1] = a, 1.0
                H += 1
    if m > 1 and n > 1:
        for k in range(m * n):
            ik, jk = k // n, k % n
            for kk in range(k + 1, m * n):
                il, jl = kk // n, kk % n
                if il > ik and jl > jk:
                    b = (pu[il] - pu[ik]) / (qu[jl] - qu[jk])
                    a = pu[ik] - b * qu[jk]
                    if abs(b - 1) <= max_scale and abs(a + (b - 1) * mid) <= max_shift:
                        hyp[H, 0], hyp[H, 1] = a, b
                        H += 1
    score = np.empty(H)
    sq = np.empty(m)
    for h in range(H):
        for i in range(m):
            best = abs(pu[i] - hyp[h, 0] - hyp[h, 1] * qu[0])
            for j in range(1, n):
                best = min(best, abs(pu[i] - hyp[h, 0] - hyp[h, 1] * qu[j]))
            best = min(best, gate)
            sq[i] = best * best
        score[h] = pairwise_sum(sq, 0, m)     # NaN past one block (redone)
    return hyp[:H], score


@numba.njit(cache=True)
def _align_each(pu, qu, hyp, gate):
    # _align_kernel(pu, a + b qu, gate, 0) for each row (a, b) of hyp: the pairs, stacked
    # (k, 2) in reverse order per row, and each row's count
    out = np.empty((hyp.shape[0] * min(pu.size, qu.size), 2), np.int64)
    count = np.empty(hyp.shape[0], np.int64)
    k = 0
    for h in range(hyp.shape[0]):
        pairs = _align_kernel(pu, hyp[h, 0] + hyp[h, 1] * qu, gate, 0.0)
        for r in range(pairs.shape[0]):   # (a slice assignment: +3 s of compile, its
            out[k + r, 0] = pairs[r, 0]   # shape-mismatch message's string code)
            out[k + r, 1] = pairs[r, 1]
        count[h] = pairs.shape[0]
        k += pairs.shape[0]
    return out[:k], count


def _first_alignments(pu, qu, hyp, gate):
    # [align_in_order(pu, a + b * qu, gate) for (a, b) in hyp], in one compiled call
    pairs, count = _align_each(pu, qu, hyp, gate)
    rows, out, k = pairs.tolist(), [], 0
    for c in count.tolist():
        out.append([tuple(p) for p in rows[k:k + c][::-1]])
        k += c
    return out


def affine_alignments(pu, qu, gate, params: DetectorParams, seed_pairs=()):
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
    seed_pairs : list of (int, int), optional
        Pairs refined as well, after the candidates' (the shift's own, from
        :func:`calib.rod_matching.match_rods`): the result is never worse than they are.

    Returns
    -------
    list of (cost px², pairs, a px, b)
        One entry per distinct assignment, by increasing cost: Σ residual² + gate² per
        peak or rod left over. Empty when no (a, b) is within the bounds.
    """
    if pu.size == 0 or qu.size == 0:
        return []
    hyp, score = _scored_hypotheses(readonly(np.ascontiguousarray(pu, dtype=float)),
                                    readonly(np.ascontiguousarray(qu, dtype=float)),
                                    float(gate), float(params.match_max_scale),
                                    float(params.match_max_shift_px))
    if not len(hyp):
        return []
    mid = 0.5 * (qu[0] + qu[-1])
    if pu.size > PAIRWISE_BLOCK:          # the kernel's score sums at most one block
        r = np.abs(pu[None, :, None] - hyp[:, None, 0:1] - hyp[:, None, 1:2] * qu[None, None, :])
        score = np.minimum(r.min(axis=2), gate).__pow__(2).sum(axis=1)
    seen, out = set(), []
    cand = np.argsort(score, kind="stable")[:params.match_candidates]
    firsts = _first_alignments(_writable(pu), _writable(qu),
                               readonly(np.ascontiguousarray(hyp[cand])), float(gate))
    # a candidate's refinement is a function of its first pairs alone, and the candidates
    # mostly share them: each refinement, fit and alignment is computed once per call
    # (a repeated first refines to the same pairs, which are then seen: each is taken once)
    fits, aligned = {}, {}
    for k1 in dict.fromkeys(tuple(f) for f in [*firsts, list(seed_pairs)] if f):
        pairs, a, b = _refine(pu, qu, list(k1), gate, fits, aligned)
        if not _in_bounds(a, b, mid, params):
            continue
        key = tuple(pairs)
        if key not in seen:
            seen.add(key)
            out.append((_cost(pu, qu, pairs, a, b, gate), pairs, a, b))
    return sorted(out, key=lambda c: c[0])


def unrivalled(pu, qu, pairs, gate, params: DetectorParams) -> bool:
    """Whether :func:`affine_alignments` seeded with ``pairs`` can only confirm them (px, as
    :func:`shift_alignment` returns them): as many peaks as predictions, each matched to its
    own in order, whose least-squares ``(a, b)`` is within the bounds and whose cost is below
    ``2 gate² - match_ambiguity_px²``. Any other in-order assignment then leaves a peak and a
    prediction over, a cost of at least ``2 gate²``: none comes first, none is about as good."""
    m = pu.size
    if m == 0 or qu.size != m or len(pairs) != m or any(i != j for i, j in pairs):
        return False
    a, b = _fit(pu, qu, pairs)
    if not _in_bounds(a, b, 0.5 * (qu[0] + qu[-1]), params):
        return False
    return _cost(pu, qu, pairs, a, b, gate) < 2.0 * gate * gate - params.match_ambiguity_px ** 2


def _refine(pu, qu, pairs, gate, fits, aligned):
    # least-squares (a, b) on the pairs, then align_in_order under it, until the pairs stop
    # changing (at most 5 fits); fits and aligned: memos by pairs and by (a, b)
    for it in range(5):
        key = tuple(pairs)
        if key not in fits:
            fits[key] = _fit(pu, qu, pairs)
        a, b = fits[key]
        if it == 4:
            break
        if (a, b) not in aligned:
            aligned[(a, b)] = align_in_order(pu, a + b * qu, gate)
        new = aligned[(a, b)]
        if new == pairs or not new:
            break
        pairs = new
    return pairs, a, b
