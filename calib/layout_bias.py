"""The predicted lit-arc shadow bias of a target layout: the planner's bias predictor.

SYNOPSIS::

    from calib.layout_bias import row_bias, ShadowTable
    total, shadow = row_bias(cameras, ill, X_w, Y_w)   # (2, rods) px each, one translation
    table = ShadowTable(cameras, ill, rods, spacing_mm, (x_lo, x_hi), (y_lo, y_hi))
    table(x0_mm, y0_mm)                                # (2, rods) px, interpolated

:func:`calib.rod_bias.predict_image` predicts the detected centre of every rod of
one image minus the projection of its axis (``total``). Two things make it up:

* the **eccentricity** of an isolated rod's lit arc, set by the angles between the
  camera and each laser. It varies smoothly over the field and the lens terms of
  Eq. 7 absorb most of it (``docs/detection.md``);
* the **neighbour part** (``shadow``): what the other rods of the translation change,
  by shadowing part of the rod's lit arc (the ray from a laser passes another rod) or
  hiding part of its visible arc. It changes from rod to rod (up to ~ -1 px on the
  default zigzag's Y_w = -400 row, which the far laser grazes) and no lens polynomial
  absorbs it. The planner bounds it per rod and counts it against a layout.

``shadow = total - (the same rod predicted alone)``. A rod can be shadowed or hidden
only if another rod's centre passes within ``2 R`` (R the rod radius) of the segment
from its centre to a laser or to a camera's projection centre (every surface point is
within R of the centre, and a blocking segment passes within R of the blocker's);
:func:`may_shadow` is that test, exact as a necessary condition, and rods it clears
are given ``shadow = 0`` without the model (the far laser grazes only the rows near
the lasers, so most of the field is cleared at no cost).
Units and frames: ``docs/conventions.md``.
"""

from __future__ import annotations

import math

import numpy as np

from .lasers import Illumination
from .rod_bias import predict_image, predict_images
from .workers import process_pool

#: Margin added to the ``2 R`` screen of :func:`may_shadow`, mm (rounding of the model's arc).
SCREEN_MARGIN_MM = 1.0
#: Grid steps of :class:`ShadowTable` in rod 0's (X_w, Y_w), mm: the shadow varies over
#: ~10 mm in Y_w near the grazing row (docs/method.md, "Planned layout").
TABLE_STEP_MM = (25.0, 5.0)
#: Grid steps of :class:`LoneTable` in a rod's (X_w, Y_w), mm: the lone-rod bias varies
#: smoothly (~1 px over the default field); bilinear error at these steps <= 0.0011 px
#: (60 random points on the default rig; 0.0006 px at 25 mm, 0.006 px at 100 mm).
LONE_STEP_MM = (50.0, 50.0)


def may_shadow(cameras, ill: Illumination, X_w, Y_w) -> np.ndarray:
    """Rods that another rod of the same translation may shadow or hide, bool (rods,).

    ``X_w``, ``Y_w``: shape (rods,), mm. True where some other rod's centre lies within
    ``2 R + SCREEN_MARGIN_MM`` of the segment from the rod's centre to a laser or to a
    camera's projection centre (a necessary condition, see the module docstring).
    """
    P = np.column_stack([np.asarray(X_w, float), np.asarray(Y_w, float)])
    ends = [np.asarray(las.position_mm[:2], float) for las in ill.lasers if las.power != 0]
    ends += [np.asarray(cam.center_w_mm[:2], float) for cam in cameras]
    reach = ill.rod_diameter_mm + SCREEN_MARGIN_MM
    out = np.zeros(len(P), bool)
    for E in ends:
        d = E - P                                                  # (m, 2) segment directions
        w = P[None, :, :] - P[:, None, :]                          # w[i, j] = P_j - P_i
        s = np.clip(np.einsum("ijk,ik->ij", w, d) / np.einsum("ik,ik->i", d, d)[:, None], 0, 1)
        q = w - s[:, :, None] * d[:, None, :]
        near = np.einsum("ijk,ijk->ij", q, q) < reach * reach
        np.fill_diagonal(near, False)
        out |= near.any(axis=1)
    return out


def alone_bias(cam, X_w, Y_w, ill: Illumination) -> np.ndarray:
    """Detected-centre bias of each rod standing alone, px, shape (N,): every rod an image
    of its own in one :func:`calib.rod_bias.predict_images` call (the bits of a
    ``predict_image`` call per rod); NaN where the model finds no spot. ``X_w, Y_w`` mm."""
    X, Y = np.ravel(np.asarray(X_w, float)), np.ravel(np.asarray(Y_w, float))
    return predict_images(cam, X, Y, np.arange(X.size), ill).bias_px


def row_bias(cameras, ill: Illumination, X_w, Y_w):
    """Predicted detected-centre bias of the rods of one translation in each camera.

    Parameters
    ----------
    cameras : (CameraParams, CameraParams)
    ill : Illumination
        Lasers, rod diameter, PSF, estimator (:func:`calib.lasers.read_illumination`).
    X_w, Y_w : array-like, shape (rods,)
        The rods of the translation, mm.

    Returns
    -------
    total : ndarray, shape (2, rods)
        Detected centre minus the axis' projection (:func:`calib.rod_bias.predict_image`), px.
    shadow : ndarray, shape (2, rods)
        Its neighbour part: ``total`` minus the same rod predicted alone, px; 0 where
        :func:`may_shadow` clears the rod. NaN where the model finds no spot.
    """
    X_w, Y_w = np.asarray(X_w, float), np.asarray(Y_w, float)
    total = np.stack([predict_image(cam, X_w, Y_w, ill).bias_px for cam in cameras])
    shadow = np.zeros_like(total)
    at = np.flatnonzero(may_shadow(cameras, ill, X_w, Y_w))
    for k, cam in enumerate(cameras):
        shadow[k, at] = total[k, at] - alone_bias(cam, X_w[at], Y_w[at], ill)
    return total, shadow


def bilinear(grid, values, pts):
    """Bilinear interpolation on a regular grid, clamped at its edges.

    ``grid``: (xs (nx,), ys (ny,)), evenly spaced; ``values``: (nx, ny, k);
    ``pts``: (N, 2). Returns (N, k). ~50x faster per call than scipy's
    RegularGridInterpolator, which the planner's search would call ~10^4 times.
    """
    pts = np.asarray(pts, float).reshape(-1, 2)
    idx, frac = [], []
    for g, p in zip(grid, pts.T):
        t = np.clip((p - g[0]) / (g[1] - g[0]), 0.0, len(g) - 1.0)
        i = np.minimum(t.astype(int), len(g) - 2)
        idx.append(i)
        frac.append((t - i)[:, None])
    (i, j), (a, b) = idx, frac
    v = values
    return ((1 - a) * (1 - b) * v[i, j] + a * (1 - b) * v[i + 1, j]
            + (1 - a) * b * v[i, j + 1] + a * b * v[i + 1, j + 1])


def _axis(lo_hi, step):
    return np.linspace(*lo_hi, max(2, math.ceil(np.ptp(lo_hi) / step) + 1))


class LoneTable:
    """The detected-centre bias of a rod alone, tabulated over its (X_w, Y_w), for the search.

    The bias of an unshadowed rod (the eccentricity of its lit arc) is a smooth
    function of where it stands; :func:`row_bias`'s ``total`` is this plus the
    neighbour part that :class:`ShadowTable` holds. Computed exactly at the nodes of
    a grid (steps :data:`LONE_STEP_MM`) and interpolated bilinearly; a node where the
    model finds no spot holds 0 and is marked in ``missing`` (:meth:`unpredicted_at`).

    Parameters
    ----------
    cameras, ill : as :func:`row_bias`
    x_range_mm, y_range_mm : (float, float)
        Bounds of the rods' X_w and Y_w, mm.
    """

    def __init__(self, cameras, ill: Illumination, x_range_mm, y_range_mm,
                 step_mm=None):
        step = LONE_STEP_MM if step_mm is None else step_mm
        xs, ys = _axis(x_range_mm, step[0]), _axis(y_range_mm, step[1])
        X, Y = np.repeat(xs, len(ys)), np.tile(ys, len(xs))     # node (i, j) at i ny + j
        vals = np.stack([alone_bias(cam, X, Y, ill) for cam in cameras],
                        axis=-1).reshape(len(xs), len(ys), len(cameras))
        self.grid = (xs, ys)
        self.missing = np.isnan(vals)                            # no spot at the node
        self.values = np.nan_to_num(vals)                        # (nx, ny, 2) px, 0 there

    def unpredicted_at(self, X_w, Y_w) -> np.ndarray:
        """Where :meth:`__call__` leans on a node with no spot (read as 0), bool (2, N)."""
        pts = np.column_stack([np.ravel(X_w), np.ravel(Y_w)])
        return bilinear(self.grid, self.missing.astype(float), pts).T > 0.0

    def __call__(self, X_w, Y_w) -> np.ndarray:
        """Interpolated lone-rod bias at the points ``X_w, Y_w`` (N,), shape (2, N) px."""
        pts = np.column_stack([np.ravel(X_w), np.ravel(Y_w)])
        return bilinear(self.grid, self.values, pts).T


def _shadow_column(job):
    """Shadow bias of the translations with rod 0 at one x0 and each y0: (ny, 2, rods), and
    how many needed the model."""
    cameras, ill, X, ys = job
    vals = np.zeros((len(ys), 2, X.size))
    n = 0
    for b, y0 in enumerate(ys):
        Y = np.full(X.size, y0)
        if may_shadow(cameras, ill, X, Y).any():
            vals[b] = np.nan_to_num(row_bias(cameras, ill, X, Y)[1])
            n += 1
    return vals, n


class ShadowTable:
    """The neighbour part of :func:`row_bias` tabulated over rod 0's (x0, y0), for the search.

    A translation of the straight target is set by rod 0's (x0, y0) alone (rods along
    +X_w, ``spacing_mm`` apart), so its shadow bias is a function of two numbers. It is
    computed exactly at the nodes of a grid (steps :data:`TABLE_STEP_MM`) where
    :func:`may_shadow` flags a rod (elsewhere it is 0 without the model) and
    interpolated bilinearly in between (clamped outside the bounds). The planner
    searches with the table and scores its final layout, and the zigzag, with
    :func:`row_bias` itself.

    Parameters
    ----------
    cameras, ill : as :func:`row_bias`
    rods : int
    spacing_mm : float
    x_range_mm, y_range_mm : (float, float)
        Bounds of rod 0's X_w and Y_w, mm.
    workers : int
        Processes that compute the nodes (the table does not depend on it).
    """

    def __init__(self, cameras, ill: Illumination, rods: int, spacing_mm: float,
                 x_range_mm, y_range_mm, step_mm=TABLE_STEP_MM, workers: int = 1):
        xs, ys = _axis(x_range_mm, step_mm[0]), _axis(y_range_mm, step_mm[1])
        off = np.arange(rods) * spacing_mm
        jobs = [(cameras, ill, x0 + off, ys) for x0 in xs]
        if workers > 1:
            with process_pool(workers) as pool:     # workers end with this process
                cols = list(pool.map(_shadow_column, jobs))
        else:
            cols = [_shadow_column(j) for j in jobs]
        vals = np.stack([c[0] for c in cols])                  # (nx, ny, 2, rods)
        self.n_modelled = sum(c[1] for c in cols)
        self.grid = (xs, ys)
        self.values = vals.reshape(len(xs), len(ys), -1)       # (nx, ny, 2 * rods) px
        self.rods = rods

    def _f(self, pts):
        return bilinear(self.grid, self.values, pts)

    def __call__(self, x0_mm: float, y0_mm: float) -> np.ndarray:
        """Interpolated shadow bias of the translation with rod 0 at (x0, y0), (2, rods) px."""
        return self._f([[x0_mm, y0_mm]])[0].reshape(2, self.rods)

    def rows(self, placement) -> np.ndarray:
        """Shadow bias of every rod of a layout (n, 2) of rod 0's (x0, y0) mm, at once:
        shape (2, n * rods) px, translations in order (rods of translation j at
        ``j * rods ...``)."""
        v = self._f(np.asarray(placement, float).reshape(-1, 2)).reshape(-1, 2, self.rods)
        return v.transpose(1, 0, 2).reshape(2, -1)


__all__ = ["LONE_STEP_MM", "LoneTable", "SCREEN_MARGIN_MM", "ShadowTable", "TABLE_STEP_MM",
           "alone_bias", "bilinear", "may_shadow", "row_bias"]
