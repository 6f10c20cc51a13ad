"""The target's placement as unknowns: each translation's in-plane rigid pose (issue 15).

SYNOPSIS::

    from calib.placement import layout_of, placed, pose_jacobian, placement_block
    lay = layout_of(obs_df)                       # translations, centres, rods of each row
    X, Y = placed(lay, poses, 1)                  # camera 1's rods where the poses put them
    dP = pose_jacobian(lay, poses, 1)             # ∂(X, Y)/∂pose of each row, (N1, 2, 3)
    print("\\n".join(summary_lines(model.fit_info["placement"])))   # the map's diagnostic

Wang et al. (2022) take each rod's world position from the target's map (their
Fig. 4): ``(X_w, Y_w)`` of the observations table. Here the map is trusted only
*within* a translation (the target is rigid; its rods stand where its drawing says
relative to each other), and each translation ``t`` may sit off where the map says by
an in-plane rigid motion about the centre ``c_t`` of its rods' map positions:

    P = c_t + R(ψ_t) (m − c_t + δ_i) + d_t,     R(ψ) = [[cos ψ, −sin ψ], [sin ψ, cos ψ]]

with ``m`` the map position of the row's rod (mm), ``d_t = (dx_t, dy_t)`` mm and ``ψ_t``
rad the translation's pose, and ``δ_i`` mm an optional offset of rod i on the target
(its printing or drilling error, mrcal's ``calobject_warp`` in spirit; zero unless the
fit estimates it). ``P`` replaces ``(X_w, Y_w)`` in Eq. 14–15, and the poses are
fitted with both cameras (:mod:`calib.placement_fit`). Their prior, the gauge and the
limits S → 0 and S → ∞: ``docs/method.md``, "Estimating the placement". The pose
derivatives are checked against central differences in ``tests/test_placement.py``.
Units and frames: ``docs/conventions.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import DegenerateDataError, InputError

#: Pose parameters per translation: dx_mm, dy_mm, psi_rad.
POSE_NAMES = ("dx_mm", "dy_mm", "psi_rad")
#: Fewest distinct rods a translation needs for its pose: two fix an offset and a rotation.
MIN_RODS = 2


@dataclass(frozen=True)
class Layout:
    """The translations of an observations table and which rod each row sees.

    Attributes
    ----------
    translations : ndarray (n,) of int
        The translation ids, ascending.
    centre_mm : ndarray (n, 2)
        ``c_t``: mean map position of each translation's distinct rods, mm.
    half_length_mm : ndarray (n,)
        Largest distance of a rod of translation t from ``c_t`` (the target's half-length
        as observed), mm: the lever arm of ψ.
    rod_xy_mm : ndarray (M, 2)
        Map position of each distinct rod (a translation and a map position), mm.
    rod_translation : ndarray (M,) of int
        Index into ``translations`` of each rod.
    row_rod : (ndarray (N1,), ndarray (N2,)) of int
        Per camera, the rod of each row of ``per_camera`` (:func:`layout_of`).
    """

    translations: np.ndarray
    centre_mm: np.ndarray
    half_length_mm: np.ndarray
    rod_xy_mm: np.ndarray
    rod_translation: np.ndarray
    row_rod: tuple

    @cached_property
    def rod_offset_mm(self) -> np.ndarray:
        """Each rod relative to its translation's centre, ``rod_xy_mm - centre_mm[t]``,
        (M, 2) mm (computed once: the poses' functions need it at every evaluation)."""
        rel = self.rod_xy_mm - self.centre_mm[self.rod_translation]
        rel.flags.writeable = False
        return rel

    @property
    def n_translations(self) -> int:
        return int(self.translations.size)

    @property
    def n_rods(self) -> int:
        return int(self.rod_xy_mm.shape[0])

    def row_translation(self, camera_id: int) -> np.ndarray:
        """Index into :attr:`translations` of each row of camera ``camera_id``, (N_k,)."""
        return self.rod_translation[self.row_rod[camera_id - 1]]


def layout_of(observations) -> Layout:
    """The :class:`Layout` of a validated observations table.

    Rows are split per camera in table order, as
    :func:`calib.observations.validate_observations` splits them. A rod is a distinct
    ``(translation, X_w, Y_w)``; both cameras' rows of it share it.

    Raises
    ------
    InputError
        No ``translation`` column (the rods cannot be grouped into rigid placements).
    DegenerateDataError
        A translation with fewer than :data:`MIN_RODS` distinct rods (its rotation is
        not determined by the cameras).
    """
    if "translation" not in observations.columns:
        raise InputError("estimating the placement needs a 'translation' column: it groups "
                         "the rods that moved together")
    cam = observations["camera"].to_numpy(float)
    tr = observations["translation"].to_numpy(float).astype(np.int64)
    X, Y = observations["X_w"].to_numpy(float), observations["Y_w"].to_numpy(float)
    order = np.lexsort((Y, X, tr))
    new = np.ones(order.size, bool)
    new[1:] = (np.diff(tr[order]) != 0) | (np.diff(X[order]) != 0) | (np.diff(Y[order]) != 0)
    inverse = np.empty(order.size, np.int64)
    inverse[order] = np.cumsum(new) - 1
    first = order[new]
    rods = np.column_stack([tr[first], X[first], Y[first]]).astype(float)
    ids, rod_t = np.unique(tr[first], return_inverse=True)
    rod_t = rod_t.ravel()
    counts = np.bincount(rod_t, minlength=ids.size)
    if np.any(counts < MIN_RODS):
        t = int(ids[np.flatnonzero(counts < MIN_RODS)[0]])
        raise DegenerateDataError(
            f"translation {t} has {int(counts.min())} rod(s); estimating its placement "
            f"(offset and rotation) needs at least {MIN_RODS}")
    centre = np.stack([np.bincount(rod_t, rods[:, k], ids.size) / counts for k in (1, 2)], 1)
    arm = np.hypot(*(rods[:, 1:] - centre[rod_t]).T)
    half = np.zeros(ids.size)
    np.maximum.at(half, rod_t, arm)
    row_rod = tuple(inverse[cam == cid] for cid in (1, 2))
    return Layout(ids, centre, half, rods[:, 1:].copy(), rod_t, row_rod)


def rotation(psi_rad: np.ndarray):
    """``R(ψ)`` and ``dR/dψ`` of each angle, shapes (..., 2, 2) (module docstring)."""
    c, s = np.cos(psi_rad), np.sin(psi_rad)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    dR = np.stack([np.stack([-s, -c], -1), np.stack([c, -s], -1)], -2)
    return R, dR


def placed(layout: Layout, poses, camera_id: int, rod_offsets_mm=None):
    """Where the poses put camera ``camera_id``'s rows' rods: ``(X, Y)`` mm, (N_k,) each.

    Parameters
    ----------
    layout : Layout
    poses : array-like, shape (n, 3)
        ``(dx_mm, dy_mm, psi_rad)`` per translation (:data:`POSE_NAMES`).
    camera_id : int
    rod_offsets_mm : array-like, shape (M, 2), optional
        ``δ`` per rod of :attr:`Layout.rod_xy_mm`, mm (target frame); default 0.
    """
    P = rods_placed(layout, poses, rod_offsets_mm)[layout.row_rod[camera_id - 1]]
    return P[:, 0], P[:, 1]


def rods_placed(layout: Layout, poses, rod_offsets_mm=None) -> np.ndarray:
    """Every rod of the layout where the poses put it, shape (M, 2), mm."""
    poses = np.asarray(poses, dtype=float).reshape(layout.n_translations, 3)
    t = layout.rod_translation
    rel = layout.rod_offset_mm
    if rod_offsets_mm is not None:
        rel = rel + np.asarray(rod_offsets_mm, dtype=float).reshape(-1, 2)
    pt = poses[t]
    c, s = np.cos(pt[:, 2]), np.sin(pt[:, 2])
    out = layout.centre_mm[t] + pt[:, :2]
    out[:, 0] += c * rel[:, 0] - s * rel[:, 1]
    out[:, 1] += s * rel[:, 0] + c * rel[:, 1]
    return out


def pose_jacobian(layout: Layout, poses, camera_id: int, rod_offsets_mm=None):
    """∂P/∂(dx, dy, ψ) of camera ``camera_id``'s rows, shape (N_k, 2, 3), and ∂P/∂δ of
    their rod, shape (N_k, 2, 2) (= R(ψ_t)); mm per mm and mm per rad."""
    poses = np.asarray(poses, dtype=float).reshape(layout.n_translations, 3)
    rr = layout.row_rod[camera_id - 1]
    t = layout.rod_translation[rr]
    rel = layout.rod_offset_mm[rr]
    if rod_offsets_mm is not None:
        rel = rel + np.asarray(rod_offsets_mm, dtype=float).reshape(-1, 2)[rr]
    c, s = np.cos(poses[t, 2]), np.sin(poses[t, 2])
    D = np.zeros((rr.size, 2, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 0, 2] = -s * rel[:, 0] - c * rel[:, 1]
    D[:, 1, 2] = c * rel[:, 0] - s * rel[:, 1]
    R = np.empty((rr.size, 2, 2))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, -s, s, c
    return D, R


def place_points(block, translation, X_w, Y_w):
    """Map positions moved by a fitted placement (``fit_info["placement"]``), mm.

    Parameters
    ----------
    block : mapping
        A model's placement block (:func:`placement_block`).
    translation : array-like, shape (N,)
        Translation id of each point; ids the block does not know stay where they are.
    X_w, Y_w : array-like, shape (N,)
        Map positions, mm (any rod of the translation, observed or not).

    Returns
    -------
    X, Y : ndarray (N,), mm
        ``c_t + R(ψ_t)(m − c_t) + d_t`` (rod offsets are not applied: they are known only
        for the observed rods).
    """
    ids = np.asarray(block["translations"], dtype=np.int64)
    t = np.asarray(translation, dtype=float).astype(np.int64)
    X = np.array(X_w, dtype=float)
    Y = np.array(Y_w, dtype=float)
    pos = np.searchsorted(ids, t)
    known = (pos < ids.size) & (ids[np.minimum(pos, ids.size - 1)] == t)
    k = pos[known]
    c = np.asarray(block["centre_mm"], dtype=float)[k]
    d = np.asarray(block["offset_mm"], dtype=float)[k]
    R, _ = rotation(np.radians(np.asarray(block["rotation_deg"], dtype=float)[k]))
    rel = np.column_stack([X[known], Y[known]]) - c
    P = c + np.einsum("nij,nj->ni", R, rel) + d
    X[known], Y[known] = P[:, 0], P[:, 1]
    return X, Y


def placed_plan(plan, translation, block) -> list:
    """A bias-correction image plan (:func:`calib.image_plan.image_plan`) with every
    rod moved where the fitted placement ``block`` puts it (:func:`place_points`):
    the detection bias depends on where the rods stand. ``translation`` (N,) is the
    observations' column; each entry's rows belong to one translation."""
    tr = np.asarray(translation)
    out = []
    for cid, rows, X, Y, pos in plan:
        t = np.full(len(X), tr[rows[0]])
        Xp, Yp = place_points(block, t, X, Y)
        out.append((cid, rows, Xp, Yp, pos))
    return out


def placement_block(layout: Layout, poses, C_poses, prior, rod_sigma_mm=None,
                    rod_offsets_mm=None, C_rods=None, nfev: int = 0) -> dict:
    """The JSON-able record of a fitted placement, ``fit_info["placement"]``.

    Parameters
    ----------
    layout : Layout
    poses : ndarray (n, 3)
        Fitted ``(dx_mm, dy_mm, psi_rad)``.
    C_poses : ndarray (3n, 3n)
        Their covariance (mm², rad²).
    prior : float or mapping
        The pose prior's σ S, mm, or :func:`calib.placement_fit.fit_placement`'s record of
        it: ``sigma_mm``, ``mode`` ("stated" or "auto"), ``redundancy`` and ``n`` (the
        pose-prior group's redundancy r = tr(I − C Λ) of its ``n`` rows), with ``auto``
        also ``log_sd`` (sd of log Ŝ, nan at a bound) and ``bound`` ("floor", "cap" or
        None) (:mod:`calib.placement_prior`).
    rod_sigma_mm : float, optional
        The rod offsets' prior σ, mm.
    rod_offsets_mm, C_rods : ndarray (M, 2), ndarray (2M, 2M), optional
        The fitted rod offsets and their covariance, when estimated.

    Returns
    -------
    dict
        ``prior_sigma_mm``, ``prior_sigma_mode``, ``prior_redundancy``, ``prior_n`` (and,
        ``auto``, ``prior_sigma_log_sd`` (None at a bound) and ``prior_sigma_bound``),
        ``rod_sigma_mm`` (or None), ``translations``, ``centre_mm``
        (n × 2), ``half_length_mm``, ``offset_mm`` (n × 2), ``offset_sigma_mm`` (n × 2),
        ``offset_corr`` (n, the correlation of dx and dy), ``rotation_deg``,
        ``rotation_sigma_deg``, ``nfev``; with rod offsets also ``rod_xy_mm`` (M × 2, map),
        ``rod_translation`` (M, ids), ``rod_offset_mm`` and ``rod_offset_sigma_mm``
        (M × 2).
    """
    n = layout.n_translations
    sd = np.sqrt(np.diag(C_poses)).reshape(n, 3)
    cxy = np.array([C_poses[3 * j, 3 * j + 1] for j in range(n)])
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.nan_to_num(cxy / (sd[:, 0] * sd[:, 1]))
    prior = {"sigma_mm": prior, "mode": "stated"} if np.isscalar(prior) else prior
    out = {"prior_sigma_mm": float(prior["sigma_mm"]), "prior_sigma_mode": prior["mode"]}
    if "redundancy" in prior:
        out.update(prior_redundancy=float(prior["redundancy"]), prior_n=int(prior["n"]))
    if prior["mode"] == "auto":
        lsd = prior["log_sd"]
        out.update(prior_sigma_log_sd=None if not math.isfinite(lsd) else float(lsd),
                   prior_sigma_bound=prior["bound"])
    out.update({"rod_sigma_mm": None if rod_sigma_mm is None else float(rod_sigma_mm),
                "translations": [int(t) for t in layout.translations],
                "centre_mm": layout.centre_mm.tolist(),
                "half_length_mm": layout.half_length_mm.tolist(),
                "offset_mm": np.asarray(poses)[:, :2].tolist(),
                "offset_sigma_mm": sd[:, :2].tolist(), "offset_corr": corr.tolist(),
                "rotation_deg": np.degrees(np.asarray(poses)[:, 2]).tolist(),
                "rotation_sigma_deg": np.degrees(sd[:, 2]).tolist(), "nfev": int(nfev)})
    if rod_offsets_mm is not None:
        out["rod_xy_mm"] = layout.rod_xy_mm.tolist()
        out["rod_translation"] = [int(layout.translations[t]) for t in layout.rod_translation]
        out["rod_offset_mm"] = np.asarray(rod_offsets_mm).tolist()
        out["rod_offset_sigma_mm"] = np.sqrt(np.diag(C_rods)).reshape(-1, 2).tolist()
    return out


def offset_size(block):
    """``(|d_t|, σ of |d_t|)`` per translation, mm, each (n,): the distance each sits off
    where the map says, its σ by first-order propagation of the (dx, dy) covariance."""
    d = np.asarray(block["offset_mm"], dtype=float)
    s = np.asarray(block["offset_sigma_mm"], dtype=float)
    rho = np.asarray(block["offset_corr"], dtype=float)
    r = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.where(r[:, None] > 0, d / r[:, None], 1.0 / math.sqrt(2.0))
    var = (g[:, 0] * s[:, 0]) ** 2 + (g[:, 1] * s[:, 1]) ** 2 \
        + 2 * g[:, 0] * g[:, 1] * rho * s[:, 0] * s[:, 1]
    return r, np.sqrt(np.maximum(var, 0.0))


#: A translation is flagged when it sits more than this many times the stated tolerance
#: (the prior's σ) off the map (ours: 3σ, as the issue asks; 1 % of true N(0, S²) draws).
FLAG_SIGMAS = 3.0


def flagged(block) -> np.ndarray:
    """Which translations sit off the map by more than :data:`FLAG_SIGMAS` × the stated
    tolerance: ``|d_t| > 3 S``, or ``|ψ_t| > 3 S / L_t`` (bool, (n,))."""
    r, _ = offset_size(block)
    S = float(block["prior_sigma_mm"])
    rot = np.radians(np.abs(np.asarray(block["rotation_deg"], dtype=float)))
    L = np.asarray(block["half_length_mm"], dtype=float)
    return (r > FLAG_SIGMAS * S) | (rot * L > FLAG_SIGMAS * S)


def prior_line(block) -> str:
    """How the block's prior σ S came about: stated, or estimated from the data
    (:mod:`calib.placement_prior`), with the pose priors' redundancy when recorded."""
    S = float(block["prior_sigma_mm"])
    if block.get("prior_sigma_mode") == "auto":
        sd, bound = block.get("prior_sigma_log_sd"), block.get("prior_sigma_bound")
        text = f"placement scatter estimated from the data (REML): S = {S:.4g} mm"
        if bound is not None:
            text += f", at the {bound} of 'auto'"
        elif sd is not None:
            text += f" (x/ {math.exp(sd):.3g}, 1 sigma)"
    else:
        text = f"map tolerance S = {S:g} mm"
    if "prior_redundancy" in block:
        text += (f"; the pixels outweigh {block['prior_redundancy']:.1f} of the "
                 f"{block['prior_n']} pose priors (their redundancy)")
    return text


def summary_lines(block) -> list[str]:
    """The map's diagnostic: each translation's estimated placement error with its σ, the
    ones beyond :data:`FLAG_SIGMAS` × the stated tolerance flagged."""
    r, sr = offset_size(block)
    S = float(block["prior_sigma_mm"])
    rot = np.asarray(block["rotation_deg"], dtype=float)
    srot = np.asarray(block["rotation_sigma_deg"], dtype=float)
    d = np.asarray(block["offset_mm"], dtype=float)
    flag = flagged(block)
    lines = [f"placement (estimated with the cameras; {prior_line(block)}):"]
    for j, t in enumerate(block["translations"]):
        line = (f"  translation {t} sits {r[j]:.2f} ± {sr[j]:.2f} mm off where the map says "
                f"(dx {d[j, 0]:+.3f}, dy {d[j, 1]:+.3f} mm), rotated {rot[j]:+.4f} ± "
                f"{srot[j]:.4f} deg")
        if flag[j]:
            line += f"  <- beyond {FLAG_SIGMAS:g} x the stated tolerance"
        lines.append(line)
    n = int(flag.sum())
    lines.append(f"  {n} of {len(flag)} translation(s) beyond {FLAG_SIGMAS:g} x {S:g} mm"
                 + (": check the map or the placement" if n else ""))
    return lines


__all__ = ["FLAG_SIGMAS", "Layout", "MIN_RODS", "POSE_NAMES", "flagged", "layout_of",
           "offset_size", "place_points", "placed", "placed_plan", "placement_block", "prior_line",
           "pose_jacobian", "rods_placed", "rotation", "summary_lines"]
