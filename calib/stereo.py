"""Stereo calibration end to end: :func:`calibrate` runs a method of the registry.

SYNOPSIS::

    import calib
    model = calib.calibrate(obs_df)                   # Eq. 10–15, method="wang2022"
    X_w, Y_w = model.measure(u1_px, u2_px)            # Eq. 16
    sX, sY = model.uncertainty(u1_px, u2_px, sigma_px=0.43)
    print(model.summary())                            # like Table 1, with 1σ
    calib.save_model(model, "model.json")             # calib.modelfile

The methods are the entries of :data:`calib.methods.METHODS`: ``"wang2022"``, the paper's
(:mod:`calib.wang2022`), and ``"ma2014"``, the baseline of
:mod:`calib.baselines.ma2014`. :func:`calibrate` validates the observations, then runs
the method's fit, or the bias-correction loop around it
(:mod:`calib.bias_correction`). The model is :class:`calib.stereo_model.StereoModel`.
Units, frames and names: ``docs/conventions.md``; method details: ``docs/method.md``.
"""

from __future__ import annotations

from dataclasses import replace

from . import calibrated_field, methods
from .errors import InputError
from .model import DEFAULT_WIDTH_PX, PARAM_NAMES
from .observations import check_targets, replace_u, validate_observations
from .parametrisation import parse as parse_parametrisation
from .stereo_model import StereoModel
from .wang2022 import calibrate_arrays

#: The calibration methods :func:`calibrate` runs (:func:`calib.methods.names`).
METHODS = methods.names()


def calibrate(observations, method: str = "wang2022", sigma_px=None,
              width_px: int = DEFAULT_WIDTH_PX, *, correct_bias: bool = False, rig=None,
              targets=None, parametrisation=None, estimate_placement: bool = False,
              placement_sigma_mm=None, rod_sigma_mm=None) -> StereoModel:
    """Calibrate a stereo line-scan rig from target observations.

    Parameters
    ----------
    observations : pandas.DataFrame
        The observations table of ``docs/conventions.md``: ``camera`` (1 or 2),
        ``X_w``, ``Y_w`` (mm), ``u`` (px, as observed), optionally ``translation``, ``rod``.
    method : str
        A calibratable method of the registry (:func:`calib.methods.names`):
        ``"wang2022"``, the paper's (Eq. 10–15), or ``"ma2014"``, the baseline.
    sigma_px : float or (float, float), optional
        Known pixel noise for the covariance; default estimated from the
        residuals, ``σ̂² = SSR / (N − p)`` (p = 8 for wang2022, 5 + d − 1 for ma2014).
    width_px : int
        Sensor width of both cameras, px.
    correct_bias, rig, targets :
        With ``correct_bias``, remove the detection bias of thick rods by
        :func:`calib.bias_correction.calibrate_corrected`; ``rig`` is a
        :class:`calib.lasers.Illumination` (or a path for
        :func:`calib.lasers.read_illumination`), ``targets`` every rod of each placement
        (refused when they disagree with the observations:
        :func:`calib.observations.check_targets`). Observations without ``translation``
        are corrected as rods standing alone.
    parametrisation : str or calib.parametrisation.Parametrisation, optional
        wang2022's unknowns and priors: ``"eq14"`` (default, the paper's),
        ``"fix_k0"``, ``"u0_prior[:SIGMA_PX]"``, ``"centre"`` (:mod:`calib.parametrisation`).
    estimate_placement : bool
        Fit each translation's in-plane pose (offset and rotation about its rods' centre)
        with both cameras instead of trusting the map: the method ``"wang2022p"``
        (:mod:`calib.placement_fit`; same as ``method="wang2022p"``). Needs ``translation``.
    placement_sigma_mm : float or "auto", optional
        The map's placement tolerance S, mm: the poses' prior σ per axis (rotation: S over
        the target's half-length); ``"auto"``, the default
        (:data:`calib.defaults.DEFAULT_PLACEMENT_SIGMA`): S estimated from the data by REML
        (:mod:`calib.placement_prior`; recorded in ``fit_info["placement"]``).
    rod_sigma_mm : float, optional
        Also fit each rod's offset on the target, with this prior σ (the target's
        precision), mm; default: the rods stand exactly where the target's drawing says.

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
    entry = methods.resolve(method, estimate_placement)
    placement_kw = {}
    if entry.placement_of is not None:
        placement_kw = {"placement_sigma_mm": placement_sigma_mm, "rod_sigma_mm": rod_sigma_mm}
    elif placement_sigma_mm is not None or rod_sigma_mm is not None:
        raise InputError("placement_sigma_mm and rod_sigma_mm are only used with "
                         "estimate_placement")
    par = parse_parametrisation(parametrisation)
    if not entry.parametrisations and not par.is_default:
        takes = ", ".join(n for n in methods.names() if methods.get(n).parametrisations)
        raise InputError(f"parametrisation {par.label()!r} applies to method {takes} only")
    if correct_bias:
        from .bias_correction import calibrate_corrected
        if targets is not None:
            check_targets(observations, targets)
        from .lasers import read_illumination
        ill = read_illumination(rig) if isinstance(rig, str | bytes) or hasattr(
            rig, "__fspath__") else rig

        per_camera = validate_observations(observations, width_px=width_px)
        field = calibrated_field.of(observations)       # the same points in every refit

        def refit(obs):
            if len(obs) != len(observations):   # rows left out (glossy rods): a new table
                return _run(entry, obs, validate_observations(obs, width_px=width_px),
                            calibrated_field.of(obs), sigma_px, width_px, par, placement_kw)
            per = replace_u(observations, per_camera, obs["u"].to_numpy(float),
                            width_px=width_px)      # the same table, u - b: only u checked
            return _run(entry, obs, per, field, sigma_px, width_px, par, placement_kw)
        return calibrate_corrected(observations, ill, refit, targets=targets,
                                   initial=_run(entry, observations, per_camera, field,
                                                sigma_px, width_px, par, placement_kw))
    per_camera = validate_observations(observations, width_px=width_px)
    return _run(entry, observations, per_camera, calibrated_field.of(observations), sigma_px,
                width_px, par, placement_kw)


def _run(entry, observations, per_camera, field, sigma_px, width_px, par, placement_kw):
    # the method's fit on validated arrays; field: where the calibration points stood
    # (calib.calibrated_field: measure flags points far outside it)
    model = entry.run(observations, per_camera, sigma_px=sigma_px, width_px=width_px,
                      parametrisation=par if entry.parametrisations else None, **placement_kw)
    return replace(model, fit_info={**model.fit_info, "field_mm": field})


__all__ = ["METHODS", "PARAM_NAMES", "StereoModel", "calibrate", "calibrate_arrays"]
