"""The Ma et al. (2014) baseline as a calibration method of the registry: a StereoModel.

SYNOPSIS::

    from calib.baselines.ma2014_model import fit
    model = fit(obs_df, per_camera)        # = calib.calibrate(obs_df, method="ma2014")

The procedure is :func:`calib.baselines.ma2014.fit`; this module wraps its result as a
:class:`calib.stereo_model.StereoModel`, the registry's fit signature
(:class:`calib.methods.Method`).
"""

from __future__ import annotations

import numpy as np

from ..defaults import DEFAULT_WIDTH_PX
from ..errors import InputError
from ..stereo_model import StereoModel
from . import ma2014


def fit(observations, per_camera, *, sigma_px=None, width_px: int = DEFAULT_WIDTH_PX,
        parametrisation=None) -> StereoModel:
    """The Ma et al. (2014) baseline (:func:`calib.baselines.ma2014.fit`) as a StereoModel.

    ``observations``: the observations table (``docs/conventions.md``); ``per_camera``:
    its validated arrays (the fit's data, not validated again). ``parametrisation`` must be
    None: the baseline has none.
    """
    if parametrisation is not None:
        raise InputError("method ma2014 takes no parametrisation")
    res = ma2014.fit(observations, width_px=width_px, sigma_px=sigma_px, validated=per_camera)
    cams = tuple(c if c.width_px == width_px else c.replace(width_px=width_px)
                 for c in res.cameras)
    info = {"solver": "linear least squares (ma2014)", "degree": res.degree,
            "n_alternations": res.n_alternations}
    info.update({f"camera{k}": {"last_change_px": float(v)}
                 for k, v in enumerate(res.last_change_px, 1)})
    return StereoModel(method="ma2014", cameras=cams,
                       lens_coeffs=tuple(np.asarray(c, dtype=float) for c in res.lens_coeffs),
                       covariance=res.covariance, sigma_px=res.sigma_px, rms_px=res.rms_px,
                       n_points=(per_camera[1][0].size, per_camera[2][0].size), fit_info=info)


__all__ = ["fit"]
