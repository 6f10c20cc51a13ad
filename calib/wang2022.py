"""The paper's calibration, ``method="wang2022"``: Eq. 10–15 on validated observations.

SYNOPSIS::

    from calib.wang2022 import calibrate_arrays
    per_camera = calib.observations.validate_observations(obs_df)
    model = calibrate_arrays(per_camera)              # a calib.stereo_model.StereoModel

Linear initialisation (Eq. 10–13, :mod:`calib.init_linear`), per-camera
Levenberg–Marquardt (Eq. 14, :mod:`calib.refine`), the joint fit (Eq. 15) and the
parameter covariance (:mod:`calib.parametrisation`). Its entry in the method registry is
:data:`calib.methods.METHODS` ``["wang2022"]``. Method details: ``docs/method.md``.
"""

from __future__ import annotations

import numpy as np

from . import lens
from . import uncertainty as unc
from .errors import DistortionNotInvertibleError
from .init_linear import init_camera
from .model import DEFAULT_WIDTH_PX, CameraParams, camera_coords
from .parametrisation import covariance as param_covariance
from .parametrisation import parse as parse_parametrisation
from .refine import refine_camera, refine_stereo, residual_jacobian
from .stereo_model import StereoModel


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


def fit(observations, per_camera: dict, *, sigma_px=None, width_px: int = DEFAULT_WIDTH_PX,
        parametrisation=None) -> StereoModel:
    """The registry's fit of wang2022 (:class:`calib.methods.Method`): ``observations`` is
    the validated table, ``per_camera`` its arrays; see :func:`calibrate_arrays`."""
    return calibrate_arrays(per_camera, sigma_px=sigma_px, width_px=width_px,
                            parametrisation=parametrisation)


__all__ = ["calibrate_arrays", "fit"]
