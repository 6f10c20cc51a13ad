"""Stereo calibration end to end and the immutable calibrated model.

SYNOPSIS::

    import calib
    model = calib.calibrate(obs_df)                   # Eq. 10–15, method="wang2022"
    X_w, Y_w = model.measure(u1_px, u2_px)            # Eq. 16
    sX, sY = model.uncertainty(u1_px, u2_px, sigma_px=0.43)
    print(model.summary())                            # like Table 1, with 1σ
    calib.save_model(model, "model.json")             # calib.modelfile

``method="wang2022"`` is the paper's method: linear initialisation (Eq. 10–13),
per-camera Levenberg–Marquardt (Eq. 14), the joint fit (Eq. 15) and the
parameter covariance (``calib.uncertainty``). ``method="ma2014"`` is the
baseline of ``calib.baselines.ma2014``. What differs between their lenses is
behind one interface, :mod:`calib.lens_models`. The model file is
:mod:`calib.modelfile`. Units, frames and names: ``docs/conventions.md``;
method details: ``docs/method.md``.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, field

import numpy as np

from . import lens
from . import uncertainty as unc
from .baselines import ma2014
from .errors import DistortionNotInvertibleError, InputError
from .frozen import freeze, readonly, thaw
from .init_linear import init_camera
from .lens_models import lens_model
from .model import DEFAULT_WIDTH_PX, PARAM_NAMES, CameraParams, camera_coords, project
from .observations import validate_observations
from .parametrisation import covariance as param_covariance
from .parametrisation import parse as parse_parametrisation
from .refine import refine_camera, refine_stereo, relative_pose, residual_jacobian
from .triangulate import triangulate

#: The calibration methods :func:`calibrate` runs.
METHODS = ("wang2022", "ma2014")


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
        Solver report: per camera and joint ``nfev``, ``njev``, ``status``.
    """

    method: str
    cameras: tuple
    lens_coeffs: tuple
    covariance: tuple = (None, None)
    sigma_px: tuple = (math.nan, math.nan)
    rms_px: tuple = (math.nan, math.nan)
    n_points: tuple = (0, 0)
    fit_info: types.MappingProxyType = field(default_factory=dict)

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

    def uncertainty(self, u1_px, u2_px, sigma_px=None, on_invalid: str = "raise"):
        """1σ of measured points from calibration noise plus the pairs' pixel noise.

        Parameters
        ----------
        u1_px, u2_px : array-like, shape (N,)
            Pixel pairs, px (measured with :meth:`measure` first).
        sigma_px : float or (float, float), optional
            Pixel noise of the pairs, px; default the calibration's ``sigma_px``;
            0 gives the calibration part alone.

        Returns
        -------
        sigma_X, sigma_Y : ndarray, shape (N,)
            mm.

        Raises
        ------
        InputError
            If the model has no covariance (ground-truth rigs, old ma2014 files).
        """
        return unc.sigma_xy(self.point_covariance(u1_px, u2_px, sigma_px, on_invalid))

    def point_covariance(self, u1_px, u2_px, sigma_px=None, on_invalid: str = "raise"):
        """Full 2×2 covariance of each measured point, shape (N, 2, 2), mm².

        The Jacobians of the method's lens model (:mod:`calib.lens_models`: Eq. 7,
        or Ma's polynomial), by the implicit function theorem
        (:func:`calib.uncertainty.point_covariance`).
        """
        if self.method not in METHODS or any(C is None for C in self.covariance):
            raise InputError(f"uncertainty is not available for this model (method "
                             f"{self.method!r} has no parameter covariance)")
        X, Y = self.measure(u1_px, u2_px, on_invalid=on_invalid)
        s = self.sigma_px if sigma_px is None else sigma_px
        lm, names = lens_model(self.method), self.covariance_names

        def lens_jac(camera_id, X_w, Y_w):
            return lm.jacobians(self.cameras[camera_id - 1], self.lens_coeffs[camera_id - 1],
                                X_w, Y_w, names)
        return unc.point_covariance(self.cameras, self.covariance, X, Y, sigma_px=s,
                                    lens_jacobians=lens_jac)

    def project(self, camera_id: int, X_w, Y_w):
        """Observed pixel u′ of world points in camera ``camera_id`` (Eq. 2, 7, 8), px."""
        if camera_id not in (1, 2):
            raise InputError(f"camera id must be 1 or 2, got {camera_id!r}")
        return project(self.cameras[camera_id - 1], X_w, Y_w,
                       lens_coeffs=self.lens_coeffs[camera_id - 1])

    def stereo_pose(self):
        """Relative pose of Eq. 15: ``(phi_deg, T_mm (2,))`` (``docs/conventions.md``)."""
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
        if self.covariance[0] is None:
            lines.append("(no parameter covariance for this model)")
        else:
            lines.append(f"1σ from sigma_px = ({self.sigma_px[0]:.4g}, {self.sigma_px[1]:.4g}) px")
        return "\n".join(lines)


def _check_lens_on_calibrated_range(cam: CameraParams, X, Y) -> None:
    """Raise unless Eq. 7 increases over the calibration points' x̃ (where it was fitted).

    Beyond them, towards the sensor edges, a noisy k2 x̃⁵ may fold; that is not
    an error of the calibration (``docs/method.md``, "Invertibility").
    """
    X_c, Z_c = camera_coords(cam, X, Y)
    x = X_c / Z_c
    lo, hi = lens.monotonic_interval(lens.eq7_coeffs(cam.k))
    if not (lo < x.min() and x.max() < hi):
        bad = lo if lo >= x.min() else hi
        raise DistortionNotInvertibleError(
            f"camera {cam.id}: fitted distortion k=({cam.k0:.6g}, {cam.k1:.6g}, {cam.k2:.6g}) "
            f"is not invertible over the calibrated field: dx'/dx = 0 at x = {bad:.4g}, "
            f"inside the calibration points' range [{x.min():.4g}, {x.max():.4g}]")


def calibrate_arrays(per_camera: dict, sigma_px=None,
                     width_px: int = DEFAULT_WIDTH_PX, parametrisation=None) -> StereoModel:
    """The paper's calibration (Eq. 10–15) on already validated arrays.

    Parameters
    ----------
    per_camera : dict
        ``{1: (X_w, Y_w, u), 2: (X_w, Y_w, u)}`` as returned by
        :func:`calib.observations.validate_observations`.
    sigma_px : float or (float, float), optional
        Known pixel noise; default: estimated from the residuals.
    parametrisation : str or calib.parametrisation.Parametrisation, optional
        Default ``"eq14"`` (the paper's); see :mod:`calib.parametrisation`.

    Raises
    ------
    ConvergenceError, DistortionNotInvertibleError, DegenerateDataError
    """
    par = parse_parametrisation(parametrisation)
    given = (None, None) if sigma_px is None else unc.per_camera(sigma_px, "sigma_px")
    fits = {}
    for cid in (1, 2):
        X, Y, u = per_camera[cid]
        cam0 = init_camera(cid, X, Y, u, width_px=width_px)
        fits[cid] = refine_camera(cam0, X, Y, u, parametrisation=par, sigma_px=given[cid - 1])
    joint = refine_stereo(fits[1].camera, fits[2].camera, per_camera[1], per_camera[2],
                          parametrisation=par,
                          sigma_px=(fits[1].prior_sigma_px, fits[2].prior_sigma_px))
    covs, sigmas, rms = [], [], []
    for cam, s in zip(joint.cameras, given):
        X, Y, u = per_camera[cam.id]
        _check_lens_on_calibrated_range(cam, X, Y)
        r, J = residual_jacobian(cam.to_vector(), cam.sign, X, Y, u)
        C, s_used = param_covariance(par, J, r, sigma_px=s, width_px=width_px)
        covs.append(C)
        sigmas.append(s_used)
        rms.append(float(np.sqrt(np.mean(r * r))))
    info = {f"camera{cid}": {"nfev": f.nfev, "njev": f.njev, "status": f.status}
            for cid, f in fits.items()}
    info["joint"] = {"nfev": joint.nfev, "njev": joint.njev, "status": joint.status}
    if not par.is_default:      # absent for Eq. 14, so that default model files are unchanged
        info["parametrisation"] = par.to_dict()
    return StereoModel(method="wang2022", cameras=joint.cameras,
                       lens_coeffs=tuple(lens.eq7_coeffs(c.k) for c in joint.cameras),
                       covariance=tuple(covs), sigma_px=tuple(sigmas), rms_px=tuple(rms),
                       n_points=(per_camera[1][0].size, per_camera[2][0].size), fit_info=info)


def calibrate_ma2014(observations, per_camera, sigma_px=None,
                     width_px: int = DEFAULT_WIDTH_PX) -> StereoModel:
    """The Ma et al. (2014) baseline (:func:`calib.baselines.ma2014.fit`) as a StereoModel."""
    fit = ma2014.fit(observations, width_px=width_px, sigma_px=sigma_px)
    cams = tuple(c if c.width_px == width_px else c.replace(width_px=width_px)
                 for c in fit.cameras)
    info = {"solver": "linear least squares (ma2014)", "degree": fit.degree,
            "n_alternations": fit.n_alternations}
    info.update({f"camera{k}": {"last_change_px": float(v)}
                 for k, v in enumerate(fit.last_change_px, 1)})
    return StereoModel(method="ma2014", cameras=cams,
                       lens_coeffs=tuple(np.asarray(c, dtype=float) for c in fit.lens_coeffs),
                       covariance=fit.covariance, sigma_px=fit.sigma_px, rms_px=fit.rms_px,
                       n_points=(per_camera[1][0].size, per_camera[2][0].size), fit_info=info)


def calibrate(observations, method: str = "wang2022", sigma_px=None,
              width_px: int = DEFAULT_WIDTH_PX, *, correct_bias: bool = False, rig=None,
              targets=None, parametrisation=None) -> StereoModel:
    """Calibrate a stereo line-scan rig from target observations.

    Parameters
    ----------
    observations : pandas.DataFrame
        The observations table of ``docs/conventions.md``: ``camera`` (1 or 2),
        ``X_w``, ``Y_w`` (mm), ``u`` (px, as observed), optionally ``translation``, ``rod``.
    method : {"wang2022", "ma2014"}
        The paper's method (Eq. 10–15) or the Ma et al. (2014) baseline.
    sigma_px : float or (float, float), optional
        Known pixel noise for the covariance; default estimated from the
        residuals, ``σ̂² = SSR / (N − p)`` (p = 8 for wang2022, 5 + d − 1 for ma2014).
    width_px : int
        Sensor width of both cameras, px.
    correct_bias, rig, targets :
        With ``correct_bias``, remove the detection bias of thick rods by
        :func:`calib.bias_correction.calibrate_corrected`; ``rig`` is a
        :class:`calib.lasers.Illumination` (or a path for
        :func:`calib.lasers.read_illumination`), ``targets`` every rod of each placement.
    parametrisation : str or calib.parametrisation.Parametrisation, optional
        wang2022's unknowns and priors: ``"eq14"`` (default, the paper's),
        ``"fix_k0"``, ``"u0_prior[:SIGMA_PX]"``, ``"centre"`` (:mod:`calib.parametrisation`).

    Returns
    -------
    StereoModel

    Raises
    ------
    InputError, DegenerateDataError
        Bad observations (:func:`calib.observations.validate_observations`).
    ConvergenceError
        The non-linear fit failed.
    DistortionNotInvertibleError
        The fitted distortion cannot be inverted over the sensor.
    """
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    par = parse_parametrisation(parametrisation)
    if method != "wang2022" and not par.is_default:
        raise InputError(f"parametrisation {par.label()!r} applies to method wang2022 only")
    if correct_bias:
        from .bias_correction import calibrate_corrected
        from .lasers import read_illumination
        ill = read_illumination(rig) if isinstance(rig, str | bytes) or hasattr(
            rig, "__fspath__") else rig

        def fit(obs):
            return calibrate(obs, method=method, sigma_px=sigma_px, width_px=width_px,
                             parametrisation=par)
        return calibrate_corrected(observations, ill, fit, targets=targets)
    per_camera = validate_observations(observations, width_px=width_px)
    if method == "ma2014":   # it validates the table itself, with its own point count check
        return calibrate_ma2014(observations, per_camera, sigma_px=sigma_px, width_px=width_px)
    return calibrate_arrays(per_camera, sigma_px=sigma_px, width_px=width_px,
                            parametrisation=par)


__all__ = ["METHODS", "PARAM_NAMES", "StereoModel", "calibrate", "calibrate_arrays",
           "calibrate_ma2014"]
