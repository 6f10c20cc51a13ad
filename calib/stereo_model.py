"""The calibrated stereo model: immutable, measures (Eq. 16) and gives its uncertainty.

SYNOPSIS::

    from calib.stereo_model import StereoModel
    model = calib.calibrate(obs_df)                   # a StereoModel (calib.stereo)
    X_w, Y_w = model.measure(u1_px, u2_px)            # Eq. 16
    sX, sY = model.uncertainty(u1_px, u2_px, sigma_px=0.43)
    print(model.summary())                            # like Table 1, with 1σ

What depends on the method that made the model (its lens, the parameters of its
covariance) is answered by the method's lens model, looked up in the method registry
(:func:`calib.methods.lens_model`). The model file is :mod:`calib.modelfile`. Units,
frames and names: ``docs/conventions.md``.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, field

import numpy as np

from . import uncertainty as unc
from .errors import InputError
from .frozen import freeze, readonly, thaw
from .methods import lens_model
from .model import project
from .placement import summary_lines
from .triangulate import triangulate


@dataclass(frozen=True, eq=False)
class StereoModel:
    """A calibrated stereo line-scan rig (immutable; arrays are read-only).

    Attributes
    ----------
    method : str
        ``"wang2022"``, ``"ma2014"`` (or ``"truth"`` for a ground-truth rig file).
    cameras : (CameraParams, CameraParams)
        Cameras 1 and 2 (for ma2014: its 5 parameters, k = 0).
    lens_coeffs : (ndarray (6,), ndarray (6,))
        Lens polynomial x̃ → x̃' of each camera (Eq. 7: ``[0, 1, k0, k1, 0, k2]``).
    covariance : (ndarray (m, m) or None, ndarray (m, m) or None)
        Parameter covariance per camera in :attr:`covariance_names` order (θ in
        rad); None when unknown. m = 8 (``PARAM_NAMES``) for wang2022; for
        ma2014 m = 5 + d − 1 (alpha, u0, θ, tx, tz, c2 … c_d of its degree-d lens).
    sigma_px : (float, float)
        Pixel noise σ per camera used for the covariance (estimated from the
        residuals, or as given to :func:`calibrate`), px.
    rms_px : (float, float)
        RMS reprojection error per camera, px.
    n_points : (int, int)
        Observations used per camera.
    fit_info : mapping
        Solver report: per camera and joint ``nfev``, ``njev``, ``status``; for
        ``wang2022p`` the fitted placements, ``"placement"`` (:mod:`calib.placement`).
    cross_covariance : ndarray (m, m) or None
        Covariance of camera 1's parameters with camera 2's (rows camera 1), or None:
        independent (wang2022's cameras are: Eq. 15 separates). ``wang2022p``'s share the
        fitted placements (:mod:`calib.placement_fit`).
    """

    method: str
    cameras: tuple
    lens_coeffs: tuple
    covariance: tuple = (None, None)
    sigma_px: tuple = (math.nan, math.nan)
    rms_px: tuple = (math.nan, math.nan)
    n_points: tuple = (0, 0)
    fit_info: types.MappingProxyType = field(default_factory=dict)
    cross_covariance: np.ndarray | None = None

    def __post_init__(self):
        cams = tuple(self.cameras)
        if len(cams) != 2 or [c.id for c in cams] != [1, 2]:
            raise InputError("a stereo model needs cameras with ids 1 and 2, in that order")
        lens = tuple(readonly(c) for c in self.lens_coeffs)
        if len(lens) != 2 or any(c.shape != (6,) for c in lens):
            raise InputError("lens_coeffs must be two arrays of 6 coefficients")
        cov = tuple(None if C is None else readonly(C) for C in self.covariance)
        if len(cov) != 2:
            raise InputError("covariance must be two matrices (or None)")
        lens_model(self.method).check(cov, lens)
        cross = self.cross_covariance
        if cross is not None:
            cross = readonly(cross)
            if cov[0] is None or cross.shape != (cov[0].shape[0], cov[1].shape[0]):
                raise InputError("cross_covariance must be m x m beside both covariances")
            object.__setattr__(self, "cross_covariance", cross)
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "lens_coeffs", lens)
        object.__setattr__(self, "covariance", cov)
        object.__setattr__(self, "sigma_px", tuple(float(v) for v in self.sigma_px))
        object.__setattr__(self, "rms_px", tuple(float(v) for v in self.rms_px))
        object.__setattr__(self, "n_points", tuple(int(v) for v in self.n_points))
        object.__setattr__(self, "fit_info", freeze(self.fit_info))

    def __eq__(self, other):
        if not isinstance(other, StereoModel):
            return NotImplemented

        def same(a, b):
            if a is None or b is None:
                return a is None and b is None
            return np.array_equal(a, b)
        return (self.method == other.method and self.cameras == other.cameras
                and all(same(a, b) for a, b in zip(self.lens_coeffs, other.lens_coeffs))
                and all(same(a, b) for a, b in zip(self.covariance, other.covariance))
                and same(self.cross_covariance, other.cross_covariance)
                and np.array_equal(self.sigma_px, other.sigma_px, equal_nan=True)
                and np.array_equal(self.rms_px, other.rms_px, equal_nan=True)
                and self.n_points == other.n_points
                and thaw(self.fit_info) == thaw(other.fit_info))

    __hash__ = None

    @property
    def covariance_names(self) -> tuple:
        """Parameter names of the rows of :attr:`covariance` (``docs/conventions.md``)."""
        return lens_model(self.method).covariance_names(self.covariance)

    # -- using the model -------------------------------------------------------------
    def measure(self, u1_px, u2_px, on_invalid: str = "raise"):
        """World coordinates of pixel pairs (Eq. 16, with the lens inverted iteratively).

        Parameters
        ----------
        u1_px, u2_px : array-like, shape (N,)
            Observed (distorted) pixel coordinates in cameras 1 and 2, px.
        on_invalid : {"raise", "nan"}
            NaN, off-sensor, non-invertible or near-parallel pairs raise
            :class:`~calib.errors.MeasurementError`, or give NaN (see
            :func:`calib.triangulate.triangulate`).

        Returns
        -------
        X_w, Y_w : ndarray, shape (N,)
            mm.
        """
        c1, c2 = self.cameras
        return triangulate(c1, c2, u1_px, u2_px, lens_coeffs1=self.lens_coeffs[0],
                           lens_coeffs2=self.lens_coeffs[1], on_invalid=on_invalid)

    def uncertainty(self, u1_px, u2_px, sigma_px=None, on_invalid: str = "raise", *,
                    points_mm=None):
        """1σ of measured points from calibration noise plus the pairs' pixel noise.

        Parameters
        ----------
        u1_px, u2_px : array-like, shape (N,)
            Pixel pairs, px (measured with :meth:`measure` first).
        sigma_px : float or (float, float), optional
            Pixel noise of the pairs, px; default the calibration's ``sigma_px``;
            0 gives the calibration part alone.
        points_mm : (ndarray (N,), ndarray (N,)), optional
            ``(X_w, Y_w)`` that :meth:`measure` gave for these pairs, mm: not measured again.

        Returns
        -------
        sigma_X, sigma_Y : ndarray, shape (N,)
            mm.

        Raises
        ------
        InputError
            If the model has no covariance (ground-truth rigs, old ma2014 files).
        """
        return unc.sigma_xy(self.point_covariance(u1_px, u2_px, sigma_px, on_invalid,
                                                  points_mm=points_mm))

    def point_covariance(self, u1_px, u2_px, sigma_px=None, on_invalid: str = "raise", *,
                         points_mm=None):
        """Full 2×2 covariance of each measured point, shape (N, 2, 2), mm².

        The Jacobians of the method's lens model (:mod:`calib.lens_models`: Eq. 7,
        or Ma's polynomial), by the implicit function theorem
        (:func:`calib.uncertainty.point_covariance`); ``points_mm`` as :meth:`uncertainty`.
        """
        if any(C is None for C in self.covariance):
            raise InputError(f"uncertainty is not available for this model (method "
                             f"{self.method!r} has no parameter covariance)")
        X, Y = (self.measure(u1_px, u2_px, on_invalid=on_invalid) if points_mm is None
                else points_mm)
        s = self.sigma_px if sigma_px is None else sigma_px
        lm, names = lens_model(self.method), self.covariance_names

        def lens_jac(camera_id, X_w, Y_w):
            return lm.jacobians(self.cameras[camera_id - 1], self.lens_coeffs[camera_id - 1],
                                X_w, Y_w, names)
        return unc.point_covariance(self.cameras, self.covariance, X, Y, sigma_px=s,
                                    lens_jacobians=lens_jac,
                                    cross_covariance=self.cross_covariance)

    def project(self, camera_id: int, X_w, Y_w):
        """Observed pixel u′ of world points in camera ``camera_id`` (Eq. 2, 7, 8), px."""
        if camera_id not in (1, 2):
            raise InputError(f"camera id must be 1 or 2, got {camera_id!r}")
        return project(self.cameras[camera_id - 1], X_w, Y_w,
                       lens_coeffs=self.lens_coeffs[camera_id - 1])

    def stereo_pose(self):
        """Relative pose of Eq. 15: ``(phi_deg, T_mm (2,))`` (``docs/conventions.md``)."""
        from .refine import relative_pose  # the optimiser's module: not on measure's path

        phi, T = relative_pose(*self.cameras)
        return math.degrees(phi), T

    def summary(self) -> str:
        """Text table like Table 1 of the paper, each value ± 1σ where known."""
        lm = lens_model(self.method)
        rows = lm.summary_rows(self.covariance_names, self.lens_coeffs)
        lines = [f"method: {self.method}",
                 f"{'parameter':<11}{'camera 1':>28}{'camera 2':>28}"]
        for name, unit, i, f, value in rows:
            cells = []
            for cam, lc, C in zip(self.cameras, self.lens_coeffs, self.covariance):
                v = value(cam, lc)
                txt = f"{v:.6g}" if abs(v) < 1e-2 and v != 0 else f"{v:.4f}"
                if C is not None:
                    sd = math.sqrt(C[i, i]) * f
                    txt += f" ± {sd:.2g}"
                cells.append(f"{txt} {unit}".rstrip())
            lines.append(f"{name:<11}{cells[0]:>28}{cells[1]:>28}")
        lines += lm.lens_lines(self.lens_coeffs)
        lines.append(f"{'RMS':<11}{self.rms_px[0]:>25.4g} px{self.rms_px[1]:>25.4g} px")
        lines.append(f"{'points':<11}{self.n_points[0]:>28d}{self.n_points[1]:>28d}")
        phi, T = self.stereo_pose()
        lines.append(f"stereo pose (Eq. 15): phi = {phi:.4f} deg, T = ({T[0]:.4f}, {T[1]:.4f}) mm")
        if "parametrisation" in self.fit_info:
            lines.append(f"parametrisation: {self.fit_info['parametrisation']['name']} "
                         "(calib.parametrisation)")
        if "bias_correction" in self.fit_info:
            lines.append(bias_correction_line(self.fit_info["bias_correction"]))
        if "placement" in self.fit_info:
            lines += summary_lines(self.fit_info["placement"])
        if self.covariance[0] is None:
            lines.append("(no parameter covariance for this model)")
        else:
            lines.append(f"1σ from sigma_px = ({self.sigma_px[0]:.4g}, {self.sigma_px[1]:.4g}) px")
        return "\n".join(lines)


def bias_correction_line(block) -> str:
    """One line on the bias-correction loop of a model's ``fit_info["bias_correction"]``
    (:func:`calib.bias_correction.calibrate_corrected`): converged or not, iterations,
    last change against the tolerance, the correction's size, unpredicted observations."""
    n, tol, last = int(block["iterations"]), float(block["tol_px"]), float(block["last_change_px"])
    what = "next change predicted" if block.get("last_change_predicted") else "last change"
    state = (f"converged in {n} iteration{'s' * (n != 1)} ({what} {last:.2g} px < "
             f"{tol:.2g} px)" if block["converged"] else
             f"NOT converged after {n} iterations (last change {last:.2g} px >= tol "
             f"{tol:.2g} px)")
    line = (f"bias correction: {state}; bias RMS {float(block['bias_rms_px']):.3g} px, "
            f"max {float(block['bias_max_px']):.3g} px")
    n_un = int(block.get("n_unpredicted", 0))
    if n_un:
        line += f"; {n_un} observation(s) with no predicted bias"
    n_out = int(block.get("n_left_out", 0))
    if n_out:
        line += f"; {n_out} observation(s) with no spot or a flagged one in the model, left out"
    return line


__all__ = ["StereoModel", "bias_correction_line"]
