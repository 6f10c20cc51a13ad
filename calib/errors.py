"""Exceptions raised by the calibration package.

Every error the package raises on bad input derives from :class:`LinescanError`;
the CLI turns it into a one-line message and exit status 2. Each subclass also
derives from the closest built-in (``ValueError`` or ``RuntimeError``) so that
generic handlers still work.
"""


class LinescanError(Exception):
    """Base class of every error the project raises on purpose."""


class InputError(LinescanError, ValueError):
    """Malformed input: missing columns, non-numeric, NaN or inf values, bad ids."""


class DegenerateDataError(InputError):
    """Input that cannot determine the model: collinear points, too few points, constant u."""


class ConvergenceError(LinescanError, RuntimeError):
    """A non-linear fit did not converge."""


class DistortionNotInvertibleError(LinescanError, ValueError):
    """Eq. 7 is not monotonic over the field of view, so it cannot be inverted."""


class ModelFileError(LinescanError, ValueError):
    """A model file is corrupt, truncated, of an unknown format or version."""


class MeasurementError(InputError):
    """Pixel pairs given to ``measure`` are NaN, off the sensor, or give parallel rays.

    ``index`` is the 0-based position of the first invalid pair (None if unknown), so
    that a caller reading a file can name its line.
    """

    def __init__(self, message: str, index=None):
        super().__init__(message)
        self.index = index


class ImageError(InputError):
    """A line image cannot be read or has an unsupported format."""


class RigError(InputError):
    """A rig file is malformed or describes an impossible rig."""


class RenderError(LinescanError, RuntimeError):
    """Rendering failed or the renderer is not available."""
