"""The information bound on the placement offsets that wang2022p estimates (issue 15).

SYNOPSIS::

    from experiments import placement_bound as pb
    P = pb.design("zigzag", 7)                         # the issue's 7 parallel translations
    b = pb.fisher_bound(P, S_mm=0.3, sigma_px=0.05)   # Bayesian Cramér–Rao bound
    b.rms_mm, b.floor_rms_mm                          # offsets' RMS bound; σ → 0 (the gauge)
    pb.fit_bound(P, 0.3, 0.05)                        # the same from the fit's own covariance
    pb.weak_directions(b, P)                          # the least seen directions, named

**The bound.** The offsets ``(dx_t, dy_t)`` of the n translations have the prior
N(0, S² I) of :mod:`calib.placement_fit` (ψ_t: N(0, (S / L_t)²)); the cameras have none
(a vague prior in the limit). For pixels u = f(q) + N(0, σ² I), q = (p1, p2, poses), the
Bayesian information is J_B = E[F(q)] + Λ with F = JᵀJ / σ² (J = ∂f/∂q) and Λ the
prior's precision (Van Trees 1968, Eq. 2.288; Gill & Levit 1995, Eq. 1): every estimator
of q from the pixels and the prior has E[(q̂ − q)(q̂ − q)ᵀ] ⪰ J_B⁻¹. The model is linear
in the poses to ~1e-6 over 0.3 mm, so F is taken at the prior's mean (poses 0, Table 1's
cameras). The offsets' block C_off of J_B⁻¹ bounds their RMS error:
RMS² ≥ tr(C_off) / (2n) (:attr:`Bound.rms_mm`).

J here is central differences of :func:`calib.model.project` through this module's own
rigid placement of the rods — not the joint fit's Jacobian — so :func:`fit_bound`, the
covariance the fit itself reports at the truth (noise-free data, S and σ told), checks
both.

**The gauge.** A rigid motion of both cameras and every placement together changes no
pixel: the three directions (common shift in X, in Y, common rotation) lie in F's null
space whatever σ is, and only the prior fixes them. As σ → 0 the bound tends to
``G (Gᵀ Λ G)⁻¹ Gᵀ`` over F's null space G (:attr:`Bound.floor_rms_mm`): a floor no
estimator and no pixel precision can beat on a given design and S. On n translations
its common shift alone is S / √n RMS (the mean of n priors of σ S, carried by all n).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from calib import synthetic
from calib.model import N_PARAMS, CameraParams, project

from . import protocol

#: Half-length of the 8-rod target, mm: ψ's prior σ is S over it (calib.placement_fit).
HALF_LENGTH_MM = 0.5 * (protocol.RODS - 1) * protocol.SPACING_MM
#: Relative step of the central differences (ours: truncation ~1e-12 of u, rounding
#: ~1e-10 of the derivative for |u| ≲ 1e4 px).
FD_STEP = 1e-6
#: Singular values of the column-scaled J below this fraction of the largest count as
#: null (ours: on the zigzag the gauge's three are ~1e-8 of it, the differences' noise,
#: and the weakest seen one 2.9e-5).
NULL_RTOL = 1e-6


def design(kind: str = "zigzag", n: int = 7, rotation_deg: float = 0.0,
           inset_mm: float = 0.0) -> pd.DataFrame:
    """Rod positions of a calibration design, ``translation, rod, X_w, Y_w`` (mm).

    ``kind``: ``"zigzag"`` (:func:`calib.synthetic.target_points`, n translations, rows
    ``inset_mm`` in from the field's Y edges) or ``"planned"`` (scenes/default.toml's
    placements from ``linescan plan``; n ignored). ``rotation_deg`` turns translation t's
    target about its centre by ``+rotation_deg`` for even t and ``−rotation_deg`` for odd
    t (ours: non-parallel placements; 0 = Wang's parallel translations)."""
    if kind == "planned":
        from calib.rig import load_rig
        P = load_rig().target.positions()
    else:
        P = synthetic.target_points(n_translations=n, inset_mm=inset_mm)
    if rotation_deg:
        P = P.copy()
        t = P["translation"].to_numpy(int)
        c = P.groupby("translation")[["X_w", "Y_w"]].transform("mean").to_numpy(float)
        a = np.radians(rotation_deg) * np.where(t % 2 == 0, 1.0, -1.0)
        d = P[["X_w", "Y_w"]].to_numpy(float) - c
        P["X_w"] = c[:, 0] + np.cos(a) * d[:, 0] - np.sin(a) * d[:, 1]
        P["Y_w"] = c[:, 1] + np.sin(a) * d[:, 0] + np.cos(a) * d[:, 1]
    return P.reset_index(drop=True)


def min_gap_px(P: pd.DataFrame, cameras=protocol.DEFAULT_CAMERAS) -> float:
    """Smallest pixel distance between two rods of one translation in either camera, px
    (``linescan plan`` asks ≥ 10 px so that neither hides the other)."""
    gaps = []
    for cam in cameras:
        for _, g in P.groupby("translation"):
            u = np.sort(project(cam, g["X_w"].to_numpy(float), g["Y_w"].to_numpy(float)))
            gaps.append(np.min(np.diff(u)))
    return float(np.min(gaps))


def _placed(P, poses):
    """The rods of ``P`` moved by ``poses`` (n, 3: dx mm, dy mm, ψ rad) about each
    translation's centre: ``c + R(ψ)(m − c) + d``."""
    t = P["translation"].to_numpy(int)
    m = P[["X_w", "Y_w"]].to_numpy(float)
    c = P.groupby("translation")[["X_w", "Y_w"]].transform("mean").to_numpy(float)
    ps = poses[t]
    r = m - c
    cs, sn = np.cos(ps[:, 2]), np.sin(ps[:, 2])
    return (c[:, 0] + cs * r[:, 0] - sn * r[:, 1] + ps[:, 0],
            c[:, 1] + sn * r[:, 0] + cs * r[:, 1] + ps[:, 1])


def pixel_jacobian(P: pd.DataFrame, cameras=protocol.DEFAULT_CAMERAS) -> np.ndarray:
    """∂u/∂q by central differences at q = (p1, p2, poses 0), px per unit of q
    (:meth:`calib.model.CameraParams.to_vector`'s units; dx, dy mm, ψ rad), shape
    (2 · rods, 16 + 3n): camera 1's rows, then camera 2's."""
    n = P["translation"].nunique()
    q0 = np.concatenate([c.to_vector() for c in cameras] + [np.zeros(3 * n)])

    def u_of(q):
        X, Y = _placed(P, q[2 * N_PARAMS:].reshape(n, 3))
        return np.concatenate([project(CameraParams.from_vector(
            c.id, q[k * N_PARAMS:(k + 1) * N_PARAMS], width_px=c.width_px), X, Y)
            for k, c in enumerate(cameras)])

    J = np.empty((2 * len(P), q0.size))
    for j in range(q0.size):
        h = FD_STEP * max(abs(q0[j]), 1.0)
        e = np.zeros_like(q0)
        e[j] = h
        J[:, j] = (u_of(q0 + e) - u_of(q0 - e)) / (2 * h)
    return J


def prior_precision(n: int, S_mm) -> np.ndarray:
    """Diagonal of Λ over q (16 + 3n): 0 for the cameras, 1/S² for dx, dy (mm⁻²),
    L²/S² for ψ (rad⁻²), L the target's half-length (:data:`HALF_LENGTH_MM`). ``S_mm``
    mm, one for all or one per translation (n,)."""
    S = np.broadcast_to(np.asarray(S_mm, float), (n,))
    pose = (np.array([1.0, 1.0, HALF_LENGTH_MM ** 2])[None, :] / S[:, None] ** 2).ravel()
    return np.concatenate([np.zeros(2 * N_PARAMS), pose])


@dataclass(frozen=True)
class Bound:
    """The Bayesian Cramér–Rao bound of one design (module docstring).

    Attributes: ``C`` (16 + 3n)² the bound on q's error covariance; ``C_off`` (2n)² its
    offsets' block, rows ``dx_0, dy_0, dx_1, ...`` (mm²); ``floor`` (2n)² the same as
    σ → 0; ``null_dim`` the dimension of F's null space (3: the gauge); ``rms_mm`` =
    √(tr C_off / 2n) and ``floor_rms_mm`` likewise of ``floor``; ``S_mm``, ``sigma_px``."""

    C: np.ndarray
    C_off: np.ndarray
    floor: np.ndarray
    null_dim: int
    rms_mm: float
    floor_rms_mm: float
    S_mm: float
    sigma_px: float


def offset_index(n: int) -> np.ndarray:
    """Indices of dx_0, dy_0, dx_1, dy_1, ... in q (16 + 3n)."""
    return (2 * N_PARAMS + 3 * np.arange(n)[:, None] + np.arange(2)).ravel()


def fisher_bound(P: pd.DataFrame, S_mm: float, sigma_px: float,
                 cameras=protocol.DEFAULT_CAMERAS, J=None) -> Bound:
    """The bound for design ``P`` (:func:`design`), prior σ ``S_mm`` (mm, one or one per
    translation: :func:`prior_precision`) and pixel σ ``sigma_px`` (px, both cameras);
    ``J``: :func:`pixel_jacobian` if already computed. ``S_mm`` of the result: the RMS
    of the per-translation S."""
    n = P["translation"].nunique()
    J = pixel_jacobian(P, cameras) if J is None else J
    lam = prior_precision(n, S_mm)
    A = np.vstack([J / sigma_px, np.diag(np.sqrt(lam))])    # whitened: AᵀA = F + Λ
    d = 1.0 / np.sqrt(np.sum(A * A, axis=0))                 # column scaling
    _, R = np.linalg.qr(A * d)
    W = d[:, None] * np.linalg.inv(R)
    C = W @ W.T
    # σ → 0: F's null space G (from the column-scaled pixels' SVD), C → G (GᵀΛG)⁻¹ Gᵀ
    Js = J * d
    _, sv, Vt = np.linalg.svd(Js)
    null = sv < NULL_RTOL * sv[0]
    G = d[:, None] * Vt[null].T
    floor = G @ np.linalg.solve(G.T @ (lam[:, None] * G), G.T)
    ix = offset_index(n)
    C_off, F_off = C[np.ix_(ix, ix)], floor[np.ix_(ix, ix)]
    return Bound(C, C_off, F_off, int(null.sum()), math.sqrt(np.trace(C_off) / ix.size),
                 math.sqrt(np.trace(F_off) / ix.size),
                 math.sqrt(np.mean(np.asarray(S_mm, float) ** 2)), float(sigma_px))


def fit_bound(P: pd.DataFrame, S_mm: float, sigma_px: float,
              cameras=protocol.DEFAULT_CAMERAS) -> float:
    """The offsets' RMS bound from the fit's own covariance: ``calibrate(method=
    "wang2022p")`` on noise-free data of ``P`` (the optimum is the truth), told S and σ;
    √(mean of the reported ``offset_sigma_mm`` squared), mm."""
    from calib.stereo import calibrate

    obs = synthetic.observe(cameras, P)
    m = calibrate(obs, method="wang2022p", sigma_px=sigma_px, placement_sigma_mm=S_mm)
    sd = np.asarray(m.fit_info["placement"]["offset_sigma_mm"], float)
    return math.sqrt(np.mean(sd ** 2))


def collective_motions(P: pd.DataFrame) -> dict:
    """Unit vectors over the offsets (dx_0, dy_0, dx_1, ...) of the collective motions of
    all translations, with c_t each translation's centre (mm) less their mean: shift X,
    shift Y, rotation (dx ∝ −c_y, dy ∝ c_x), scale Y (dy ∝ c_y), shear X (dx ∝ c_y), scale
    X (dx ∝ c_x), shear Y (dy ∝ c_x), bend X (dx ∝ c_y², less its mean)."""
    c = P.groupby("translation")[["X_w", "Y_w"]].mean().to_numpy(float)
    c = c - c.mean(axis=0)
    one, zero = np.ones(len(c)), np.zeros(len(c))
    parts = {"shift X": (one, zero), "shift Y": (zero, one), "rotation": (-c[:, 1], c[:, 0]),
             "scale Y": (zero, c[:, 1]), "shear X": (c[:, 1], zero),
             "scale X": (c[:, 0], zero), "shear Y": (zero, c[:, 0]),
             "bend X": (c[:, 1] ** 2 - np.mean(c[:, 1] ** 2), zero)}
    out = {}
    for k, (dx, dy) in parts.items():
        v = np.column_stack([dx, dy]).ravel()
        if np.linalg.norm(v) > 1e-9:
            out[k] = v / np.linalg.norm(v)
    return out


#: The five collective motions that parallel translations barely show the pixels.
WEAK_FIVE = ("shift X", "shift Y", "rotation", "scale Y", "shear X")


def motion_sd(b: Bound, P: pd.DataFrame) -> dict:
    """The bound's sd along each unit collective motion v of :func:`collective_motions`,
    √(vᵀ C_off v), over S: 1 where the pixels add nothing to the prior along it."""
    return {m: math.sqrt(v @ b.C_off @ v) / b.S_mm for m, v in collective_motions(P).items()}


def weak_directions(b: Bound, P: pd.DataFrame, k: int = 6) -> pd.DataFrame:
    """The ``k`` largest-variance eigenvectors of ``b.C_off``: per eigenvector its sd (mm),
    sd / S (1: the pixels add nothing to the prior along it), the share of it (cos²) in
    each collective motion of :func:`collective_motions` and in the span of
    :data:`WEAK_FIVE` (orthonormalised), and the best-matching motion's name."""
    w, V = np.linalg.eigh(b.C_off)
    order = np.argsort(w)[::-1][:k]
    mot = collective_motions(P)
    Q, _ = np.linalg.qr(np.column_stack([mot[m] for m in WEAK_FIVE if m in mot]))
    rows = []
    for i, j in enumerate(order):
        v = V[:, j]
        share = {m: float((u @ v) ** 2) for m, u in mot.items()}
        best = max(share, key=share.get)
        sd = math.sqrt(w[j])
        rows.append({"rank": i + 1, "sd_mm": sd, "sd_over_S": sd / b.S_mm,
                     "best": best, "best_share": share[best],
                     "weak_five_share": float(np.sum((Q.T @ v) ** 2)), **share})
    return pd.DataFrame(rows)


__all__ = ["Bound", "FD_STEP", "HALF_LENGTH_MM", "NULL_RTOL", "WEAK_FIVE",
           "collective_motions", "design", "fisher_bound", "fit_bound", "min_gap_px",
           "motion_sd", "offset_index", "pixel_jacobian", "prior_precision",
           "weak_directions"]
