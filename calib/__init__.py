"""Calibration of stereo line-scan cameras for 2-D measurement (Wang, Zhao & Zheng 2022).

SYNOPSIS::

    import calib
    model = calib.calibrate(observations_df, method="wang2022")   # or "ma2014"
    X_w, Y_w = model.measure(u1_px, u2_px)
    sX, sY = model.uncertainty(u1_px, u2_px, sigma_px=0.4)
    calib.save_model(model, "model.json"); model = calib.load_model("model.json")

Conventions (units, pixel centres, frames, signs): ``docs/conventions.md``.
"""

from importlib import import_module

from .errors import (  # noqa: F401
    ConvergenceError,
    DegenerateDataError,
    DistortionNotInvertibleError,
    ImageError,
    InputError,
    LinescanError,
    MeasurementError,
    ModelFileError,
    RenderError,
    RigError,
)

# Public names re-exported lazily, so that importing the package stays cheap.
_LAZY = {
    "TABLE1": "calib.model",          # numpy: not needed by `linescan --help`
    "CameraParams": "calib.model",
    "project": "calib.projection",    # the one projection; get_gradients=True for J
    "calibrate": "calib.stereo",
    "StereoModel": "calib.stereo_model",
    "load_model": "calib.modelfile",
    "save_model": "calib.modelfile",
    "detect_line": "calib.detect",
    "detect_image": "calib.rod_matching",
    "read_line_image": "calib.line_image",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'calib' has no attribute {name!r}")
