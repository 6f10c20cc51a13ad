"""Imaging model of one line-scan camera in the viewing plane (Eq. 1–4, 7–9).

SYNOPSIS::

    from calib.model import CameraParams, project
    cam = CameraParams(id=1, alpha_px=1427.8, u0_px=1030.7, theta_deg=26.99,
                       tx_mm=-65.28, tz_mm=1450.9, k1=-0.0443, k2=-0.16)
    u_px = project(cam, X_w_mm, Y_w_mm)

Frames, signs, units and the order of parameters are defined once in
``docs/conventions.md``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import NamedTuple

import numpy as np

from . import distortion, projection
from .defaults import DEFAULT_WIDTH_PX
from .errors import InputError


class Param(NamedTuple):
    """One row of :data:`PARAMS`: how one camera parameter is named, stored and shown."""

    name: str            #: in optimiser vectors, Jacobians, covariances (θ in rad)
    field: str           #: CameraParams attribute and model-file key (θ in degrees)
    unit: str            #: unit of ``name`` (covariance units in the model file)
    field_unit: str      #: unit of ``field`` as tables show it ("" for none)
    to_field: float      #: factor from ``name``'s unit to ``field``'s (θ: 180/π)
    fmt: str             #: format of a value in the report tables


#: The one table of a camera's parameters, in optimiser order (``docs/conventions.md``).
PARAMS = (
    Param("alpha_px", "alpha_px", "px", "px", 1.0, "{:.4f}"),
    Param("u0_px", "u0_px", "px", "px", 1.0, "{:.4f}"),
    Param("theta_rad", "theta_deg", "rad", "deg", 180.0 / math.pi, "{:.4f}"),
    Param("tx_mm", "tx_mm", "mm", "mm", 1.0, "{:.4f}"),
    Param("tz_mm", "tz_mm", "mm", "mm", 1.0, "{:.4f}"),
    Param("k0", "k0", "1", "", 1.0, "{:.4e}"),
    Param("k1", "k1", "1", "", 1.0, "{:.4e}"),
    Param("k2", "k2", "1", "", 1.0, "{:.4e}"),
)
#: Order of one camera's parameters in optimiser vectors, Jacobians, covariances.
PARAM_NAMES = tuple(p.name for p in PARAMS)
#: The same parameters as CameraParams fields / model-file keys (θ in degrees).
FIELD_NAMES = tuple(p.field for p in PARAMS)
#: Units of :data:`PARAM_NAMES`.
PARAM_UNITS = tuple(p.unit for p in PARAMS)
N_PARAMS = len(PARAMS)
#: The parameters of the 1-D projective model (Eq. 1–4) alone, without distortion.
N_PROJECTIVE = 5


def sign(camera_id: int) -> int:
    """Sign factor ``(-1)^(k+1)`` of Eq. 2: +1 for camera 1, −1 for camera 2."""
    if camera_id not in (1, 2):
        raise InputError(f"camera id must be 1 or 2, got {camera_id!r}")
    return 1 if camera_id == 1 else -1


@dataclass(frozen=True)
class CameraParams:
    """Immutable parameters of one line-scan camera (Eq. 1, 2, 7).

    Attributes
    ----------
    id : int
        Camera number, 1 or 2 (selects the sign of Eq. 2).
    alpha_px, u0_px : float
        Focal length and principal point, px.
    theta_deg : float
        Rotation θ of Eq. 2, degrees (the stored value; see ``theta_rad``).
    tx_mm, tz_mm : float
        Translation of Eq. 2, mm; ``tz_mm > 0``.
    k0, k1, k2 : float
        Distortion coefficients of Eq. 7.
    width_px : int
        Number of pixels on the line.
    """

    id: int
    alpha_px: float
    u0_px: float
    theta_deg: float
    tx_mm: float
    tz_mm: float
    k0: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    width_px: int = DEFAULT_WIDTH_PX

    def __post_init__(self):
        sign(self.id)
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("id", "width_px"):
                if isinstance(v, bool) or not isinstance(v, int | np.integer):
                    raise InputError(f"camera {f.name} must be an integer, got {v!r}")
                object.__setattr__(self, f.name, int(v))
                continue
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise InputError(
                    f"camera {self.id}: {f.name} must be a number, got {v!r}") from None
            if not math.isfinite(fv):
                raise InputError(f"camera {self.id}: {f.name} must be finite, got {v!r}")
            object.__setattr__(self, f.name, fv)
        if self.alpha_px <= 0:
            raise InputError(f"camera {self.id}: alpha_px must be > 0, got {self.alpha_px}")
        if self.tz_mm <= 0:
            raise InputError(f"camera {self.id}: tz_mm must be > 0, got {self.tz_mm}")
        if self.width_px < 2:
            raise InputError(f"camera {self.id}: width_px must be >= 2, got {self.width_px}")

    # -- derived values ----------------------------------------------------------
    @property
    def sign(self) -> int:
        """``(-1)^(id+1)`` of Eq. 2."""
        return sign(self.id)

    @property
    def theta_rad(self) -> float:
        return math.radians(self.theta_deg)

    @property
    def k(self) -> tuple[float, float, float]:
        return (self.k0, self.k1, self.k2)

    @property
    def center_w_mm(self) -> np.ndarray:
        """Projection centre in the world plane, shape (2,), mm."""
        A = R_cam_world(self)
        return -A.T @ np.array([self.tx_mm, self.tz_mm])

    def xd_range(self) -> tuple[float, float]:
        """Distorted normalised coordinates of the sensor edges ``u = -0.5, width - 0.5``."""
        return ((-0.5 - self.u0_px) / self.alpha_px,
                (self.width_px - 0.5 - self.u0_px) / self.alpha_px)

    # -- conversions -------------------------------------------------------------
    def to_vector(self) -> np.ndarray:
        """Parameters as a float64 vector in the order of :data:`PARAM_NAMES`."""
        return np.array([self.alpha_px, self.u0_px, self.theta_rad, self.tx_mm, self.tz_mm,
                         self.k0, self.k1, self.k2])

    @classmethod
    def from_vector(cls, camera_id: int, p, width_px: int = DEFAULT_WIDTH_PX) -> CameraParams:
        """Inverse of :meth:`to_vector`; ``p`` has shape (8,) (or (5,), no distortion)."""
        p = np.asarray(p, dtype=float)
        if p.shape not in ((N_PROJECTIVE,), (N_PARAMS,)):
            raise InputError(f"parameter vector must have 5 or 8 entries, got shape {p.shape}")
        k = p[N_PROJECTIVE:] if p.size == N_PARAMS else (0.0, 0.0, 0.0)
        return cls(id=camera_id, alpha_px=p[0], u0_px=p[1], theta_deg=math.degrees(p[2]),
                   tx_mm=p[3], tz_mm=p[4], k0=k[0], k1=k[1], k2=k[2], width_px=width_px)

    def to_dict(self) -> dict:
        return asdict(self)

    def replace(self, **changes) -> CameraParams:
        return replace(self, **changes)


def R_cam_world(cam: CameraParams) -> np.ndarray:
    """Rotation part A of the world → camera pose: ``(X_c, Z_c) = A (X_w, Y_w) + (tx, tz)`` (Eq. 2).

    Shape (2, 2); det A = −1 for camera 1, +1 for camera 2 (``docs/conventions.md``).
    """
    s, c = math.sin(cam.theta_rad), math.cos(cam.theta_rad)
    g = cam.sign
    return np.array([[-s, c], [g * c, g * s]])


def H_from_params(cam: CameraParams) -> np.ndarray:
    """The 6-vector ``[h11, h12, h13, h21, h22, h23]`` of Eq. 3, scaled so ``h23 = tz``."""
    a, u0, tx, tz, g = cam.alpha_px, cam.u0_px, cam.tx_mm, cam.tz_mm, cam.sign
    s, c = math.sin(cam.theta_rad), math.cos(cam.theta_rad)
    return np.array([-a * s + g * u0 * c, a * c + g * u0 * s, a * tx + u0 * tz,
                     g * c, g * s, tz])


def params_from_H(camera_id: int, H, width_px: int = DEFAULT_WIDTH_PX) -> CameraParams:
    """Intrinsic and extrinsic parameters from an H of Eq. 3 known up to scale (Eq. 13).

    θ is recovered with ``atan2`` and the sign of Eq. 2 (the paper's tan⁻¹
    loses the quadrant), and the scale's sign is chosen so that ``tz > 0``.
    Distortion is zero.

    Raises
    ------
    InputError
        If H cannot come from a camera with ``alpha > 0`` and ``tz > 0``.
    """
    H = np.asarray(H, dtype=float)
    if H.shape != (6,) or not np.all(np.isfinite(H)):
        raise InputError(f"H must be 6 finite numbers, got {H!r}")
    norm = math.hypot(H[3], H[4])
    if norm == 0.0 or H[5] == 0.0:
        raise InputError("H is degenerate: h21 = h22 = 0 or h23 = 0")
    h = H / (norm if H[5] > 0 else -norm)            # now h21² + h22² = 1 and tz = h23 > 0
    g = sign(camera_id)
    theta = math.atan2(g * h[4], g * h[3])
    u0 = h[0] * h[3] + h[1] * h[4]
    alpha = g * (h[1] * h[3] - h[0] * h[4])
    if alpha <= 0:
        raise InputError(f"H gives alpha = {alpha:.6g} <= 0 for camera {camera_id}: "
                         "the observations do not match this camera's orientation")
    tz = h[5]
    tx = (h[2] - u0 * tz) / alpha
    return CameraParams(id=camera_id, alpha_px=alpha, u0_px=u0, theta_deg=math.degrees(theta),
                        tx_mm=tx, tz_mm=tz, width_px=width_px)


def camera_coords(cam: CameraParams, X_w, Y_w):
    """World plane → camera frame (Eq. 2): returns ``(X_c, Z_c)`` in mm, shape of inputs."""
    X_w = np.asarray(X_w, dtype=float)
    Y_w = np.asarray(Y_w, dtype=float)
    s, c = math.sin(cam.theta_rad), math.cos(cam.theta_rad)
    X_c = -s * X_w + c * Y_w + cam.tx_mm
    Z_c = cam.sign * (c * X_w + s * Y_w) + cam.tz_mm
    return X_c, Z_c


def project(cam: CameraParams, X_w, Y_w, lens_coeffs=None):
    """Distorted pixel coordinate u′ of world points (Eq. 2, 7, 8).

    :func:`calib.projection.project` without gradients (arguments and NaN behind
    the camera as there).

    Parameters
    ----------
    cam : CameraParams
    X_w, Y_w : array-like, shape (N,) or broadcastable
        World coordinates in the viewing plane, mm.
    lens_coeffs : array-like, shape (6,), optional
        A lens polynomial (:mod:`calib.lens`) used instead of the camera's Eq. 7.

    Returns
    -------
    u_px : ndarray
        Observed (distorted) pixel coordinate, px. Points behind the camera
        (``Z_c <= 0``) give NaN.
    """
    return projection.project(cam, X_w, Y_w, lens_coeffs)


def jacobian_params(cam: CameraParams, X_w, Y_w) -> np.ndarray:
    """∂u′/∂p of :func:`project`, shape (N, 8), columns in :data:`PARAM_NAMES` order.

    From :func:`calib.projection.project` (``get_gradients=True``).
    """
    return projection.project(cam, X_w, Y_w, get_gradients=True)[1]


def jacobian_world(cam: CameraParams, X_w, Y_w) -> np.ndarray:
    """∂u′/∂(X_w, Y_w) of :func:`project`, shape (N, 2), px/mm (:mod:`calib.projection`)."""
    return projection.project(cam, X_w, Y_w, get_gradients=True)[2]


def undistorted_x(cam: CameraParams, u_px):
    """Undistorted normalised coordinate x̃ of observed pixels ``u_px`` (inverse of Eq. 7, 8).

    NaN where ``u_px`` is NaN or cannot be inverted.
    """
    xd = (np.asarray(u_px, dtype=float) - cam.u0_px) / cam.alpha_px
    return distortion.undistort(xd, cam.k)


def ray_world(cam: CameraParams, u_px):
    """Back-projected rays of observed pixels in the world plane.

    Returns
    -------
    origin_mm : ndarray, shape (2,)
        Projection centre ``(X_w, Y_w)``.
    direction : ndarray, shape (N, 2)
        Unit direction of each ray (towards ``Z_c > 0``).
    """
    x = np.atleast_1d(undistorted_x(cam, u_px))
    A = R_cam_world(cam)
    d_c = np.stack([x, np.ones_like(x)], axis=-1)
    d_w = d_c @ A                       # A is orthogonal: A^T d_c, row-wise
    d_w /= np.linalg.norm(d_w, axis=-1, keepdims=True)
    return cam.center_w_mm, d_w


#: Table 1 of Wang et al. (2022): the authors' calibrated rig, our default rig.
TABLE1 = (
    CameraParams(id=1, alpha_px=1427.8011, u0_px=1030.6550, theta_deg=26.9879,
                 tx_mm=-65.2791, tz_mm=1450.9167, k0=1.0494e-05, k1=-0.0443, k2=-0.1600),
    CameraParams(id=2, alpha_px=1408.8619, u0_px=1036.0369, theta_deg=-27.3719,
                 tx_mm=-30.2287, tz_mm=1368.9819, k0=3.4067e-03, k1=-0.0210, k2=-0.1403),
)
