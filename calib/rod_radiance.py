"""The radiance a line-scan camera records off the rods: samples of their lit, visible surface.

SYNOPSIS::

    from calib.rod_radiance import surface_samples
    v_px, w, rod = surface_samples(cam, X_w_mm, Y_w_mm, ill)        # one image's rods
    v_px, w, rod = surface_samples(cam, X_w_mm, Y_w_mm, ill, image=labels)   # many images

The physics of :mod:`calib.rod_bias` (its module docstring lists it): which surface points
each camera sees, which each laser lights (with neighbour shadowing), their radiance
(Lambert, or the BRDF of :func:`calib.microfacet.brdf`), and the Jacobian ``dv/dphi`` of
Eq. 2, 7, 8 that turns the integral over the surface angle into one over the pixel
coordinate. ``image`` groups rods into independent images (the placements of a
calibration): rods shade and hide only rods of their own image, so that all images of
one camera are sampled in one call, element for element as one call per image.

The per-sample arithmetic runs compiled (``_lit_terms``, ``_weights``), each numpy
expression's operations in its order; what numpy computes with other bits than a kernel
would (``arccos``, ``arctan2``, ``cos``/``sin``, the BLAS product ``v @ aim``) stays in
numpy. ``tests/test_rod_radiance.py`` pins every output bit against the numpy code.
Units and frames: ``docs/conventions.md``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .beam_profile import band_irradiance
from .errors import InputError
from .lasers import Illumination
from .microfacet import brdf
from .model import CameraParams
from .numba_cache import readonly
from .projection import project

#: Surface samples per rod over its visible arc (midpoint rule in the surface angle).
N_ARC = 64
#: A glossy rod's samples over its visible arc are at least this over its GGX alpha: the
#: lobe is ~alpha wide in the surface angle. 12.8 keeps 64 from alpha 0.2 up; at 0.05 the
#: model moved by 0.013 px RMS from 64 to 256 samples and not at all from 256 to 1024
#: (reports/surface_validation.csv, 16384-spp renders).
GLINT_SAMPLES_PER_ALPHA = 12.8


#: Rounding allowance of the clearance's culling (``_clear_kernel``), mm: circles whose
#: lower bound exceeds the nearest distance found by more than this are skipped. The
#: distances' rounding is ~1e-13 mm at 10^3 mm; 1e-6 mm is our choice, far above it.
CLEAR_MARGIN_MM = 1e-6


@numba.njit(cache=True)
def _clear_kernel(A, bx, by, owner, centres, radius, image, first, stop, n_arc, shared):
    # per sample k: the clearance c of the segment A[k] -> (bx, by) from the nearest other
    # circle of its image (min over circles of the centre's distance from the segment,
    # minus the radius; inf with none), then the clear fraction of its arc element from
    # the clearances of its rod's consecutive samples (a shadow's or occluder's edge placed
    # within its element by linear interpolation: midpoint rule error O(h^2), not O(h));
    # 1 where the image holds no other rod
    K = A.shape[0]
    best = np.full(K, np.inf)
    dx, dy, L2 = np.empty(K), np.empty(K), np.empty(K)
    for k in range(K):
        dx[k], dy[k] = bx - A[k, 0], by - A[k, 1]
        L2[k] = dx[k] * dx[k] + dy[k] * dy[k]
    lb, order = np.empty(centres.shape[0]), np.empty(centres.shape[0], np.int64)
    for r0 in range(0, K, n_arc):             # one rod's samples: the same other circles
        o = owner[r0]
        # each other circle's distance from the segment rod centre -> B, minus the radius:
        # a lower bound of its distance from every sample's segment (each lies within
        # the radius of it); nearest first, and none whose bound exceeds the farthest
        # sample's nearest distance so far (it cannot be any sample's nearest: the minimum,
        # hence every bit, is the same as over all circles; CLEAR_MARGIN_MM covers rounding)
        ex, ey = bx - centres[o, 0], by - centres[o, 1]
        e2 = ex * ex + ey * ey
        n_c = 0
        for m in range(first[o], stop[o]):
            if m == o or image[m] != image[o]:
                continue
            wx, wy = centres[m, 0] - centres[o, 0], centres[m, 1] - centres[o, 1]
            s = (wx * ex + wy * ey) / e2 if e2 > 0.0 else 0.0
            s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
            qx, qy = wx - s * ex, wy - s * ey
            b = math.sqrt(qx * qx + qy * qy) - radius
            j = n_c                                          # insertion by bound
            while j > 0 and lb[j - 1] > b:
                lb[j], order[j] = lb[j - 1], order[j - 1]
                j -= 1
            lb[j], order[j] = b, m
            n_c += 1
        far = np.inf
        for i in range(n_c):
            if lb[i] > far + CLEAR_MARGIN_MM:
                break
            m = order[i]
            cx, cy = centres[m, 0], centres[m, 1]
            worst = 0.0
            for k in range(r0, r0 + n_arc):
                wx, wy = cx - A[k, 0], cy - A[k, 1]
                s = (wx * dx[k] + wy * dy[k]) / L2[k]
                s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
                qx, qy = wx - s * dx[k], wy - s * dy[k]
                d = qx * qx + qy * qy
                if d < best[k]:
                    best[k] = d
                worst = max(worst, best[k])
            far = math.sqrt(worst)
    c = np.empty(K)
    for k in range(K):
        c[k] = math.sqrt(best[k]) - radius
    f = np.empty(K)
    for r0 in range(0, K, n_arc):
        for i in range(n_arc):
            k = r0 + i
            if not shared[k]:
                f[k] = 1.0
                continue
            rate = 0.0
            if n_arc > 2:
                if i == 0:
                    rate = abs(c[k + 1] - c[k])
                elif i == n_arc - 1:
                    rate = abs(c[k] - c[k - 1])
                else:
                    rate = abs((c[k + 1] - c[k - 1]) / 2.0)
            if rate > 0:
                v = 0.5 + c[k] / rate
                if v < 0.0:
                    v = 0.0
                elif v > 1.0:
                    v = 1.0
                f[k] = v
            else:
                f[k] = 1.0 if c[k] > 0 else 0.0
    return f


@numba.njit(cache=True)
def _lit_terms(H, nrm, Lp, z, fan_ok, pd, ht, d_ref, off, flat, s, c, g, tz, two_alpha,
               any_shared, rod, centres, radius, image, first, stop, n_arc, shared, cx, cy):
    # per sample k (K of H, nrm) and laser l (L): whether it is lit and seen (ok), its clear
    # fraction towards camera and laser (lit), the irradiance E (power, inverse square,
    # sheet spreading, cos n·l), the sheet's half-thickness h_las there and, for a flat
    # sheet, the overlap of the band with the pixel's half-height h_pix (Z_c / 2 alpha,
    # Eq. 2); the operations of surface_samples' numpy expressions, in their order
    K, L = H.shape[0], Lp.shape[0]
    if any_shared:
        seen = _clear_kernel(H, cx, cy, rod, centres, radius, image, first, stop, n_arc,
                             shared)
    else:
        seen = np.ones(K)
    h_pix = np.empty(K)
    for k in range(K):
        h_pix[k] = (g * (c * H[k, 0] + s * H[k, 1]) + tz) / two_alpha
    ok = np.zeros((L, K), np.bool_)
    lit, E, h_las = np.empty((L, K)), np.empty((L, K)), np.empty((L, K))
    overlap, cos_n, r = np.zeros((L, K)), np.empty((L, K)), np.empty((L, K))
    for q in range(L):
        if any_shared:
            toward = _clear_kernel(H, Lp[q, 0], Lp[q, 1], rod, centres, radius, image,
                                   first, stop, n_arc, shared)
        else:
            toward = np.ones(K)
        for k in range(K):
            vx, vy = H[k, 0] - Lp[q, 0], H[k, 1] - Lp[q, 1]
            r[q, k] = np.sqrt(vx * vx + vy * vy)
            cos_n[q, k] = -(nrm[k, 0] * vx + nrm[k, 1] * vy) / r[q, k]
            ok[q, k] = (seen[k] > 0) & (cos_n[q, k] > 0) & (z[q, k] > 0) & fan_ok[q, k]
            lit[q, k] = seen[k] * toward[k]
            zz = z[q, k] if ok[q, k] else 1.0
            rr = r[q, k] if ok[q, k] else 1.0
            E[q, k] = pd[q] / (zz * zz * (zz / rr)) * cos_n[q, k]
            h_las[q, k] = ht[q] * zz / d_ref[q]
            if flat[q]:      # np.clip(np.minimum(..) - np.maximum(..), 0, None), its NaN and 0
                a, b = h_pix[k], off[q] + h_las[q, k]
                lo = a if (a <= b or a != a) else b
                a, b = -h_pix[k], off[q] - h_las[q, k]
                hi = a if (a >= b or a != a) else b
                d = lo - hi
                overlap[q, k] = d if (d > 0.0 or d != d) else 0.0
    return ok, lit, E, h_las, overlap, cos_n, r, h_pix


@numba.njit(cache=True)
def _weights(ok, lit, E, f, overlap, h_pix, glossy, J, nrm, radius, dphi):
    # each sample's radiance (every laser's lit * E [* BRDF f] * overlap / (2 h_pix), then
    # Lambert's 1/pi unless glossy) times |du'/dphi| dphi (Eq. 2, 7, 8): the weight w
    L, K = ok.shape
    w = np.zeros(K)
    for q in range(L):
        for k in range(K):
            e = E[q, k] * f[q, k] if glossy else E[q, k]
            w[k] += lit[q, k] * e * overlap[q, k] / (2.0 * h_pix[k]) if ok[q, k] else 0.0
    for k in range(K):
        rad = w[k] if glossy else w[k] / math.pi
        w[k] = rad * (np.abs(J[k, 0] * (-nrm[k, 1]) + J[k, 1] * nrm[k, 0]) * radius * dphi[k])
    return w


@numba.njit(cache=True)
def _half_cosines(H, nrm, cx, cy, v, r):
    # per sample k (K of H, nrm) and each laser's (L K of v, r: H - laser, |v|) the cosines
    # of the BRDF: n·c (K,), n·h and c·h (L K,), with c = (C - H) / |C - H| towards the
    # camera at (cx, cy), l = -v / r towards the laser and h = (l + c) / |l + c|: numpy's
    # operations in its order (_norm, a0 b0 + a1 b1), element for element
    K = H.shape[0]
    tc = np.empty((K, 2))
    nv = np.empty(K)
    for k in range(K):
        dx, dy = cx - H[k, 0], cy - H[k, 1]
        d = np.sqrt(dx * dx + dy * dy)
        tc[k, 0], tc[k, 1] = dx / d, dy / d
        nv[k] = nrm[k, 0] * tc[k, 0] + nrm[k, 1] * tc[k, 1]
    nh, vh = np.empty(v.shape[0]), np.empty(v.shape[0])
    for q in range(v.shape[0]):
        k = q % K
        hx, hy = -v[q, 0] / r[q] + tc[k, 0], -v[q, 1] / r[q] + tc[k, 1]
        d = np.sqrt(hx * hx + hy * hy)
        hx, hy = hx / d, hy / d
        nh[q] = nrm[k, 0] * hx + nrm[k, 1] * hy
        vh[q] = tc[k, 0] * hx + tc[k, 1] * hy
    return nv, nh, vh


def _runs(image: np.ndarray):
    """For each rod of ``image`` (labels (M,), int64): the first and stop index of the rods
    the clearance looks at, shape (M,) each: its image's run when each image's rods are
    consecutive, else all."""
    M = image.size
    starts = np.flatnonzero(np.diff(image, prepend=image[:1] - 1))
    if np.unique(image[starts]).size != starts.size:
        return np.zeros(M, np.int64), np.full(M, M, np.int64)
    ends = np.append(starts[1:], M)
    run = np.repeat(np.arange(starts.size), np.diff(np.append(starts, M)))
    return starts[run], ends[run]


def _norm(a):
    # row-wise length of a (K, 2) array, as np.linalg.norm(a, axis=1) computes it
    return np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1])


def surface_samples(cam: CameraParams, X_w, Y_w, ill: Illumination, n_arc: int = N_ARC,
                    image=None):
    """Radiance-weighted samples of the visible surface of every rod of one image.

    Parameters
    ----------
    cam : CameraParams
    X_w, Y_w : array-like, shape (N,)
        Rod axes in the viewing plane, mm.
    ill : Illumination
    n_arc : int
        Samples per rod over its visible arc (a glossy finish: at least
        ``GLINT_SAMPLES_PER_ALPHA / alpha``; the shapes below then hold that number).
    image : array-like of int, shape (N,), optional
        Which image each rod stands in: rods shade and hide only the rods of their own
        image (default: all in one). Each sample is the same as from a call per image.

    Returns
    -------
    v_px : ndarray, shape (N * n_arc,)
        Distorted pixel coordinate ``u'`` of each sample (Eq. 2, 7, 8).
    w : ndarray, shape (N * n_arc,)
        Its contribution to the integral of radiance over ``u'``, radiance · px.
    rod : ndarray of int, shape (N * n_arc,)
        The rod each sample belongs to.
    """
    P = np.stack([np.asarray(X_w, float).ravel(), np.asarray(Y_w, float).ravel()], axis=1)
    n = len(P)
    if not ill.surface.is_matte:          # resolve the lobe: >= GLINT_SAMPLES_PER_ALPHA / alpha
        n_arc = max(n_arc, math.ceil(GLINT_SAMPLES_PER_ALPHA / ill.surface.roughness_alpha))
    R = 0.5 * ill.rod_diameter_mm
    C = cam.center_w_mm
    to_cam = C - P
    dist = _norm(to_cam)
    if np.any(dist <= R):
        raise InputError("a rod contains the camera's projection centre")
    half = np.arccos(R / dist)                                        # visible half-arc
    t = (np.arange(n_arc) + 0.5) / n_arc * 2.0 - 1.0                  # midpoints in (-1, 1)
    phi = np.arctan2(to_cam[:, 1], to_cam[:, 0])[:, None] + t[None, :] * half[:, None]
    dphi = (2.0 * half / n_arc)[:, None] * np.ones_like(phi)
    rod = np.repeat(np.arange(n), n_arc)
    phi, dphi = phi.ravel(), dphi.ravel()
    nrm = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    H = P[rod] + R * nrm                                              # surface points (K, 2)
    img = np.zeros(n, np.int64) if image is None else np.asarray(image, np.int64).ravel()
    if img.shape != (n,):
        raise InputError("image must hold one label per rod")
    labels, count = np.unique(img, return_counts=True)
    # samples whose image holds another rod (the others are never shaded nor hidden)
    shared = np.repeat(count[np.searchsorted(labels, img)] > 1, n_arc)
    any_shared = bool(shared.any())

    first, stop = _runs(img) if any_shared else (np.zeros(n, np.int64),) * 2

    # per laser in numpy, for their bits: the fan test's arctan2 (numpy's SIMD one is not
    # the C library's that a kernel calls) and z = v · aim (a BLAS product, fused there)
    lasers = [las for las in ill.lasers if las.power != 0]
    L, K = len(lasers), len(H)
    Lp, z, fan_ok = np.empty((L, 2)), np.empty((L, K)), np.empty((L, K), bool)
    pd, ht, d_ref, off, v_all = np.empty(L), np.empty(L), np.empty(L), np.empty(L), []
    for i, las in enumerate(lasers):
        Lp[i] = las.position_mm[:2]
        aim = np.asarray(las.aim_mm[:2], float) - Lp[i]
        d = float(np.linalg.norm(aim))
        aim /= d
        v = H - Lp[i]
        z[i] = v @ aim
        across = v[:, 0] * aim[1] - v[:, 1] * aim[0]
        fan_ok[i] = np.abs(np.arctan2(across, z[i])) <= math.radians(las.fan_deg) / 2.0
        pd[i], ht[i], d_ref[i], off[i] = las.power * d**2, 0.5 * las.thickness_mm, d, \
            las.offset_mm
        v_all.append(v)
    flat = [las.profile == "flat" for las in lasers]
    Hk = readonly(np.ascontiguousarray(H))                 # the kernels' surface points
    ok, lit, E, h_las, overlap, cos_n, r, h_pix = _lit_terms(
        Hk, readonly(nrm), readonly(Lp), readonly(z),
        readonly(fan_ok), readonly(pd), readonly(ht), readonly(d_ref), readonly(off),
        readonly(np.array(flat, bool)), math.sin(cam.theta_rad), math.cos(cam.theta_rad),
        float(cam.sign), cam.tz_mm, 2.0 * cam.alpha_px, any_shared, readonly(rod),
        readonly(np.ascontiguousarray(P)), float(R), readonly(img), readonly(first),
        readonly(stop), n_arc, readonly(shared), float(C[0]), float(C[1]))
    for i, las in enumerate(lasers):
        if not flat[i]:
            overlap[i] = band_irradiance(las.profile, -h_pix - off[i], h_pix - off[i],
                                         2.0 * h_las[i])
    glossy = not ill.surface.is_matte
    f = np.empty((0, K))
    if glossy and L:  # sr^-1: BRDF · irradiance, every laser's samples in one (elementwise) call
        nv, nh, vh = _half_cosines(Hk, readonly(nrm),
                                   float(C[0]), float(C[1]),
                                   readonly(np.concatenate(v_all)), readonly(r.ravel()))
        sel = ok.ravel()                                  # lit and seen: the others are 0
        f = np.zeros(sel.size)
        f[sel] = brdf(ill.surface, ill.rod_reflectance, cos_n.ravel()[sel],
                      np.tile(nv, L)[sel], nh[sel], vh[sel])
        f = f.reshape(L, K)
    u_px, _, J = project(cam, H[:, 0], H[:, 1], get_gradients=True)
    w = _weights(ok, lit, E, readonly(f), overlap, h_pix, glossy, readonly(J), readonly(nrm),
                 float(R), readonly(dphi))
    return u_px, w, rod
