"""The line-scan camera as a Mitsuba sensor plugin ``linescan`` (Eq. 1, 7, 8).

SYNOPSIS::

    from sim.sensor import sensor_dict
    scene_dict["cam1"] = sensor_dict(cam, R, t, psf_sigma_px=0.8)
    img = mi.render(mi.load_dict(scene_dict), sensor=0, spp=256)   # shape (1, 2048, 3)

For a film sample at ``p ∈ [0, 1)²`` the sensor

1. maps ``p_x`` to the observed pixel coordinate ``u' = p_x · width − 0.5``
   (pixel convention of ``docs/conventions.md``), then adds a Gaussian offset
   of standard deviation ``psf_sigma_px`` (the lens point-spread function along
   the line, applied *before* the film's box filter integrates the pixel);
2. turns ``u'`` into the distorted normalised ``x̃' = (u' − u0) / alpha``
   (Eq. 8) and inverts Eq. 7 by :data:`NEWTON_STEPS` vectorised Newton steps
   (:func:`undistort_dr`: Dr.Jit's traced kernels cannot call numba, so this is
   the one copy of :func:`calib.lens.invert_point`, for lenses that
   :func:`calib.lens.check_invertible` — the one invertible interval — accepts
   over the whole sensor; any other lens is refused, RenderError);
3. gives the ray the pixel's physical height: ``ỹ = (p_y − 0.5) / alpha``
   (square pixels), so a laser sheet must fall inside that footprint;
4. emits the world ray from the 3-D camera pose ``(R, t)`` (world → camera,
   ``X_c`` along the line, ``Y_c`` normal to the viewing plane, ``Z_c`` the optical
   axis) with weight 1, so the film records radiance.

All camera numbers are ``dr.opaque``: :meth:`set_camera` changes them without
recompiling the render kernel. The class is built per Mitsuba variant by
:func:`register`; Mitsuba is imported lazily.
"""

from __future__ import annotations

import math

import numpy as np

from calib import lens
from calib.defaults import DEFAULT_PSF_SIGMA_PX
from calib.errors import DistortionNotInvertibleError, RenderError

from .mitsuba_env import mitsuba

PLUGIN_NAME = "linescan"
#: Newton steps for Eq. 7 starting from x̃ = x̃'. Distortions whose Newton
#: iteration needs more than a few steps are far outside any real lens.
NEWTON_STEPS = 8

_classes: dict[str, type] = {}


def undistort_dr(xd, k0, k1, k2, steps: int = NEWTON_STEPS):
    """Invert Eq. 7 on Dr.Jit arrays by ``steps`` fixed Newton steps from ``x = x̃'``.

    The Dr.Jit copy of :func:`calib.lens.invert_point`. ``tests/test_render.py`` pins
    the two over the whole sensor for lenses that :func:`calib.lens.check_invertible`
    accepts, up to those at the edge of the invertible interval: ``|Δx̃| · p'(x̃) <=
    1e-6`` (the ray lands within 1e-6 of the pixel's x̃', 0.0014 px at alpha = 1428;
    float32 rounding divided by the slope).

    Parameters
    ----------
    xd : mi.Float (or float)
        Distorted normalised coordinates x̃'.
    k0, k1, k2 : mi.Float (or float)
        Distortion coefficients of Eq. 7.

    Returns
    -------
    Same type as ``xd``: x̃ (float32 in single-precision variants).
    """
    x = xd
    for _ in range(steps):
        x2 = x * x
        f = x + x2 * (k0 + x * (k1 + k2 * x2)) - xd
        df = 1.0 + x * (2.0 * k0 + x * (3.0 * k1 + 5.0 * k2 * x2))
        x = x - f / df
    return x


def pose_axes(R, t):
    """Camera centre and the world directions of the camera axes.

    Parameters
    ----------
    R : array-like, shape (3, 3)
        World → camera rotation (rows: ``X_c, Y_c, Z_c`` axes in world coordinates).
    t : array-like, shape (3,)
        Translation, mm: ``P_c = R P_w + t``.

    Returns
    -------
    origin_mm : ndarray, shape (3,)
        ``C = −Rᵀ t``.
    axes : ndarray, shape (3, 3)
        Rows ``e_x, e_y, e_z`` (unit vectors in world coordinates).
    """
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    if R.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(R))
                                                    and np.all(np.isfinite(t))):
        raise RenderError(f"camera pose must be a finite (3,3) R and (3,) t, got {R.shape}, "
                          f"{t.shape}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-9):
        raise RenderError("camera pose R is not orthonormal")
    return -R.T @ t, R.copy()


def _build_class(mi, dr):
    """Define the sensor class for the active variant."""

    def opaque_vec(v):
        v = [float(x) for x in v]
        return mi.Vector3f(*(dr.opaque(mi.Float, x) for x in v))

    class LineScanSensor(mi.Sensor):
        """Mitsuba sensor of one line-scan camera; see the module docstring."""

        def __init__(self, props):
            super().__init__(props)
            self.m_needs_sample_3 = True          # aperture sample drives the PSF offset
            self.camera_id = int(props.get("camera_id", 0))
            size = self.film().size()
            self.width_px = int(size[0])
            if int(size[1]) != 1:
                raise RenderError(f"linescan sensor needs a film of height 1, got {size[1]}")
            m = np.array(props.get("pose_matrix").matrix, dtype=float).reshape(4, 4)
            self.set_camera(alpha_px=props.get("alpha_px"), u0_px=props.get("u0_px"),
                            k=(props.get("k0", 0.0), props.get("k1", 0.0),
                               props.get("k2", 0.0)),
                            R=m[:3, :3], t=m[:3, 3],
                            psf_sigma_px=props.get("psf_sigma_px", DEFAULT_PSF_SIGMA_PX))

        def set_camera(self, alpha_px, u0_px, k, R, t, psf_sigma_px):
            """Replace every camera number (opaque: no recompilation)."""
            if not (alpha_px > 0 and math.isfinite(alpha_px) and math.isfinite(u0_px)):
                raise RenderError(f"bad linescan camera alpha={alpha_px}, u0={u0_px}")
            if not (psf_sigma_px >= 0 and math.isfinite(psf_sigma_px)):
                raise RenderError(f"psf_sigma_px must be >= 0, got {psf_sigma_px}")
            xd_range = ((-0.5 - u0_px) / alpha_px, (self.width_px - 0.5 - u0_px) / alpha_px)
            try:                        # the one invertible interval (calib.lens)
                lens.check_invertible(lens.eq7_coeffs(k), *xd_range,
                                      f"linescan camera {self.camera_id}'s distortion {tuple(k)}")
            except DistortionNotInvertibleError as e:
                raise RenderError(str(e)) from None
            origin, axes = pose_axes(R, t)
            self.alpha = dr.opaque(mi.Float, float(alpha_px))
            self.u0 = dr.opaque(mi.Float, float(u0_px))
            self.k0, self.k1, self.k2 = (dr.opaque(mi.Float, float(v)) for v in k)
            self.sigma = dr.opaque(mi.Float, float(psf_sigma_px))
            self.origin = opaque_vec(origin)
            self.ex, self.ey, self.ez = (opaque_vec(a) for a in axes)

        def _ray(self, time, position_sample, aperture_sample):
            # Box–Muller: one standard normal from the 2-D aperture sample
            r = dr.sqrt(-2.0 * dr.log(1.0 - aperture_sample.x))
            g = r * dr.cos(2.0 * dr.pi * aperture_sample.y)
            u = position_sample.x * self.width_px - 0.5 + self.sigma * g
            x = undistort_dr((u - self.u0) / self.alpha, self.k0, self.k1, self.k2)
            y = (position_sample.y - 0.5) / self.alpha
            d = dr.normalize(self.ex * x + self.ey * y + self.ez)
            ray = mi.Ray3f(mi.Point3f(self.origin), d)   # maxt = inf
            ray.time = time
            return ray

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            return self._ray(time, sample2, sample3), mi.Spectrum(1.0)

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray = mi.RayDifferential3f(self._ray(time, sample2, sample3))
            return ray, mi.Spectrum(1.0)

        def bbox(self):
            o = np.array(self.origin, dtype=float).ravel()
            return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*o))

        def to_string(self):
            return f"LineScanSensor[width={self.width_px}]"

    return LineScanSensor


def register(mi=None):
    """Register the ``linescan`` plugin for the current variant; return its class."""
    mi = mi or mitsuba()
    import drjit as dr
    variant = mi.variant()
    if variant not in _classes:
        cls = _build_class(mi, dr)
        mi.register_sensor(PLUGIN_NAME, lambda props: cls(props))
        _classes[variant] = cls
    return _classes[variant]


def sensor_dict(cam, R, t, psf_sigma_px: float = DEFAULT_PSF_SIGMA_PX) -> dict:
    """``mi.load_dict`` entry of one line-scan camera.

    Parameters
    ----------
    cam : calib.model.CameraParams
        Intrinsics and distortion (``alpha_px, u0_px, k0, k1, k2, width_px``).
    R, t : array-like, shapes (3, 3), (3,)
        3-D pose, world → camera (see :func:`pose_axes`), mm.
    psf_sigma_px : float
        Standard deviation of the Gaussian PSF along the line, px.
    """
    mi = mitsuba()
    register(mi)
    m = np.eye(4)
    m[:3, :3] = np.asarray(R, dtype=float)
    m[:3, 3] = np.asarray(t, dtype=float)
    return {
        "type": PLUGIN_NAME,
        "alpha_px": float(cam.alpha_px), "u0_px": float(cam.u0_px),
        "k0": float(cam.k0), "k1": float(cam.k1), "k2": float(cam.k2),
        "psf_sigma_px": float(psf_sigma_px),
        "pose_matrix": mi.ScalarTransform4d(m.tolist()),   # double: R stays orthonormal
        "film": {"type": "hdrfilm", "width": int(cam.width_px), "height": 1,
                 "rfilter": {"type": "box"}, "pixel_format": "rgb",
                 "component_format": "float32"},
        "sampler": {"type": "independent"},
    }


def plane_pose(cam):
    """3-D pose of an ideally aligned camera from Eq. 2: ``(R, t)`` with ``Y_c = s_k Z_w``."""
    s, c = math.sin(cam.theta_rad), math.cos(cam.theta_rad)
    g = cam.sign
    R = np.array([[-s, c, 0.0], [0.0, 0.0, g], [g * c, g * s, 0.0]])
    return R, np.array([cam.tx_mm, 0.0, cam.tz_mm])
