"""The lens model of a calibration method: Eq. 7 (wang2022) or Ma's polynomial (ma2014).

SYNOPSIS::

    from calib.methods import lens_model             # the registry maps a method to its lens
    lm = lens_model("ma2014")
    names = lm.covariance_names(model.covariance)     # rows of the covariance
    J_params, J_world = lm.jacobians(cam, coeffs, X_w_mm, Y_w_mm, names)

A :class:`~calib.stereo.StereoModel` stores, per camera, the 5 projective
parameters (:class:`~calib.model.CameraParams`), a lens polynomial
(:mod:`calib.lens`) and a covariance over the method's parameters. What
depends on the method — which parameters the covariance has, their
Jacobians, how the summary shows them, whether the model file must store the
polynomial — is answered by its lens model: :class:`Eq7Lens` (the paper's
k0, k1, k2; also the ground-truth rigs, ``"truth"``) or :class:`PolynomialLens`
(Ma et al. 2014, ``c2 … c_d``). Parameter names: ``docs/conventions.md``.

The lens triplet
----------------
Every lens model has the same three methods, with one signature (as Kornia's
``distort_points_X`` / ``undistort_points_X`` / ``dx_distort_points_X``)::

    xd = lm.distort(x, lens_coeffs)               # x̃ -> x̃'  (Eq. 7, or the polynomial)
    x = lm.undistort(xd, lens_coeffs)             # x̃' -> x̃  (calib.lens.invert)
    dxd_dx, dxd_dlens = lm.jacobian(x, lens_coeffs)

``x``, ``xd``: normalised coordinates (dimensionless), any shape S;
``lens_coeffs``: the camera's lens polynomial, shape (6,) (:meth:`lens_coeffs`).
``distort`` returns shape S; ``undistort`` shape S, NaN outside the image of
:func:`calib.lens.invertible_interval` (the one inversion and its one
interval); ``jacobian`` returns ∂x̃'/∂x̃, shape S, and ∂x̃'/∂(lens parameters),
shape S + (len(lens_params),), columns named by :attr:`lens_params`
(Eq7Lens: k0, k1, k2; PolynomialLens: c2 … c5). The projection's own Jacobians
(Eq. 2, 7, 8, through :mod:`calib.projection`) are :meth:`jacobians`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from . import distortion, lens
from .baselines.ma2014 import MAX_DEGREE, jacobians, param_names
from .errors import InputError
from .model import N_PARAMS, N_PROJECTIVE, PARAM_NAMES, PARAMS
from .projection import project


class SummaryRow(NamedTuple):
    """One parameter row of :meth:`calib.stereo.StereoModel.summary`."""

    label: str                   #: parameter name as shown
    unit: str                    #: its unit ("" for none)
    index: int                   #: its row in the covariance
    scale: float                 #: factor from the covariance's unit to the shown one
    value: Callable              #: ``value(cam, lens_coeffs) -> float``


class Eq7Lens:
    """Eq. 7: the lens is ``(0, 1, k0, k1, 0, k2)`` of the camera's own k; 8 parameters."""

    stores_coeffs = False           # the model file rebuilds the polynomial from k
    lens_params = ("k0", "k1", "k2")

    def lens_coeffs(self, cam) -> np.ndarray:
        """The lens polynomial of ``cam`` (shape (6,))."""
        return lens.eq7_coeffs(cam.k)

    @staticmethod
    def _k(lens_coeffs):
        c = lens.check_coeffs(lens_coeffs, 0)
        if c[0] != 0 or c[1] != 1 or c[4] != 0:
            raise InputError(f"an Eq. 7 lens is (0, 1, k0, k1, 0, k2), got {tuple(c)}")
        return c[2], c[3], c[5]

    def distort(self, x, lens_coeffs):
        """x̃' of x̃ by Eq. 7 (:func:`calib.distortion.distort`); the triplet (module doc)."""
        return distortion.distort(x, self._k(lens_coeffs))

    def undistort(self, xd, lens_coeffs):
        """x̃ of x̃' (:func:`calib.lens.invert`); the triplet (module doc)."""
        self._k(lens_coeffs)
        return lens.invert(lens_coeffs, xd)

    def jacobian(self, x, lens_coeffs):
        """∂x̃'/∂x̃ (shape of x) and ∂x̃'/∂(k0, k1, k2) (shape + (3,)) of Eq. 7."""
        k = self._k(lens_coeffs)
        return distortion.d_distort_dx(x, k), distortion.d_distort_dk(x)

    def covariance_orders(self) -> tuple:
        """The parameter orders a model file's covariance may have (first: the default)."""
        return (PARAM_NAMES,)

    def covariance_names(self, covariance) -> tuple:
        """Names of the covariance rows (:data:`calib.model.PARAM_NAMES`)."""
        return PARAM_NAMES

    def check(self, covariance, lens_coeffs) -> None:
        """Raise InputError unless each covariance is None or 8 × 8."""
        if any(C is not None and C.shape != (N_PARAMS, N_PARAMS) for C in covariance):
            raise InputError("covariance must be two 8x8 matrices (or None)")

    def jacobians(self, cam, coeffs, X_w, Y_w, names):
        """∂u′/∂p (N, 8) and ∂u′/∂(X_w, Y_w) (N, 2) of Eq. 2, 7, 8 at world points (mm)."""
        return project(cam, X_w, Y_w, get_gradients=True)[1:]

    def summary_rows(self, names, lens_coeffs) -> list[SummaryRow]:
        """Rows of :meth:`StereoModel.summary`, one per parameter of :data:`PARAMS`."""
        return [SummaryRow(p.field, p.field_unit, i, p.to_field,
                           lambda cam, c, f=p.field: getattr(cam, f))
                for i, p in enumerate(PARAMS)]

    def lens_lines(self, lens_coeffs) -> list[str]:
        return []


class PolynomialLens:
    """Ma et al. (2014): ``(0, 1, c2, …, c_d, 0…)`` fitted per camera; 5 + d − 1 parameters."""

    stores_coeffs = True
    lens_params = tuple(f"c{j}" for j in range(2, lens.N_COEFFS))

    def lens_coeffs(self, cam) -> np.ndarray:
        raise InputError("an ma2014 model needs its lens coefficients (they are not in k)")

    def distort(self, x, lens_coeffs):
        """x̃' = p(x̃) (:func:`calib.lens.evaluate`); the triplet (module doc)."""
        return lens.evaluate(lens.check_coeffs(lens_coeffs, 0), x)

    def undistort(self, xd, lens_coeffs):
        """x̃ of x̃' (:func:`calib.lens.invert`); the triplet (module doc)."""
        return lens.invert(lens_coeffs, xd)

    def jacobian(self, x, lens_coeffs):
        """p'(x̃) (shape of x) and ∂x̃'/∂(c2, …, c5) = x̃^j (shape + (4,))."""
        c = lens.check_coeffs(lens_coeffs, 0)
        x = np.asarray(x, dtype=float)
        return lens.derivative(c, x), x[..., None] ** np.arange(2, lens.N_COEFFS)

    def covariance_orders(self) -> tuple:
        return tuple(param_names(d) for d in range(1, MAX_DEGREE + 1))

    def covariance_names(self, covariance) -> tuple:
        """Names of the covariance rows, from its size (``()`` without a covariance)."""
        m = next((C.shape[0] for C in covariance if C is not None), None)
        return () if m is None else param_names(m - N_PROJECTIVE + 1)

    def check(self, covariance, lens_coeffs) -> None:
        """Raise unless ``covariance`` fits lenses ``(0, 1, c2 … c_d, 0 …)`` of one degree d."""
        shapes = {C.shape for C in covariance if C is not None}
        if not shapes:
            return
        m = shapes.pop()[0] if len(shapes) == 1 else -1
        m_max = N_PROJECTIVE + MAX_DEGREE - 1
        if shapes or not N_PROJECTIVE <= m <= m_max \
                or any(C is not None and C.shape != (m, m) for C in covariance):
            raise InputError(f"ma2014 covariance must be two m x m matrices, m = 5 + degree - 1 "
                             f"(5 to {m_max}), the same for both cameras")
        for k, c in enumerate(lens_coeffs, 1):
            if c[0] != 0 or c[1] != 1 or np.any(c[m - 3:] != 0):
                raise InputError(f"camera {k}: lens coefficients {list(c)} do not match a "
                                 f"{m}x{m} ma2014 covariance (c0 = 0, c1 = 1, c{m - 3}.. = 0)")

    def jacobians(self, cam, coeffs, X_w, Y_w, names):
        """:func:`calib.baselines.ma2014.jacobians` for the degree that ``names`` implies."""
        return jacobians(cam, coeffs, X_w, Y_w, len(names) - N_PROJECTIVE + 1)

    def summary_rows(self, names, lens_coeffs) -> list[SummaryRow]:
        """The 5 projective parameters, then its lens terms c2 … c_d."""
        rows = Eq7Lens().summary_rows(names, lens_coeffs)[:N_PROJECTIVE]
        nz = [j for c in lens_coeffs for j in range(2, lens.N_COEFFS) if c[j] != 0]
        d = len(names) - N_PROJECTIVE + 1 if names else max(nz, default=1)
        rows += [SummaryRow(f"c{j}", "", N_PROJECTIVE + j - 2, 1.0,
                            lambda cam, c, j=j: float(c[j])) for j in range(2, d + 1)]
        return rows

    def lens_lines(self, lens_coeffs) -> list[str]:
        return [f"lens {k}: " + ", ".join(f"c{j}={v:.6g}" for j, v in enumerate(c))
                for k, c in enumerate(lens_coeffs, 1)]
