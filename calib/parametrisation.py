"""Parametrisations of the fits: Eq. 14 as published, k0 fixed, a u0 prior, or the centre.

SYNOPSIS::

    import calib
    from calib.parametrisation import parse, of_model
    model = calib.calibrate(obs, parametrisation="fix_k0")       # k0 = 0 held, 7 unknowns
    model = calib.calibrate(obs, parametrisation="u0_prior:20")  # + prior u0 ~ N(centre, 20²)
    model = calib.calibrate(obs, parametrisation="centre")       # C instead of (tx, tz)
    of_model(model)                       # Parametrisation('fix_k0', None), from fit_info

Why: the weakest direction of Eq. 14's normal matrix is a rotation of the camera
about its projection centre, in which u0, θ, tx and k0 move together (Eq. 7's
x̃² term with α and u0 mimics the 1-D homography of that rotation;
``docs/method.md``, "Parametrisation"). The options:

``"eq14"`` (default)
    The paper's 8 unknowns ``alpha_px, u0_px, theta_rad, tx_mm, tz_mm, k0, k1, k2``.
``"fix_k0"``
    k0 held at 0 (7 unknowns per camera): it removes the x̃² term that trades
    against the rotation. Biased where the true k0 is not 0. It is what wins in
    ``reports/parametrisation.md`` (analytic and rendered data).
``"centre"``
    The projection centre ``(X_w, Y_w)`` mm instead of ``(tx, tz)`` among the
    unknowns (camera 1's in the joint fit, camera 2 following by φ, T): a
    bijection, so the same optimum, and a rotation about the centre moves θ alone.
``"u0_prior[:SIGMA]"``
    One extra residual per camera, ``(σ_px / SIGMA) (u0 − c)`` with ``c =
    (width_px − 1)/2`` the sensor centre (``docs/conventions.md``) and σ_px the
    pixel noise (given, or estimated from the Eq. 14 fit first): the MAP
    estimate under a Gaussian prior u0 ~ N(c, SIGMA²) px. Default SIGMA
    :data:`DEFAULT_U0_SIGMA_PX`.

The joint fit (Eq. 15) applies the same: camera 2's k0 and u0 are unknowns of
the joint vector too. A model records a non-default parametrisation in
``fit_info["parametrisation"]`` (``{"name": ..., "u0_sigma_px": ...}``);
files without it are Eq. 14 (:func:`of_model`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import uncertainty as unc
from .defaults import DEFAULT_WIDTH_PX
from .errors import InputError
from .model import N_PARAMS

#: The parametrisations :func:`parse` knows, default first.
NAMES = ("eq14", "fix_k0", "u0_prior", "centre")
DEFAULT = "eq14"
#: Default prior σ on u0, px: Table 1's principal points lie 7 and 12.5 px from the
#: sensor centre; 20 px is a loose prior that does not contradict them.
DEFAULT_U0_SIGMA_PX = 20.0
#: Index of u0, θ, tx and k0 in PARAM_NAMES order.
U0, THETA, TX, K0 = 1, 2, 3, 5


@dataclass(frozen=True)
class Parametrisation:
    """Which unknowns the per-camera and joint fits estimate, and which priors they add.

    Attributes
    ----------
    name : str
        One of :data:`NAMES`.
    u0_sigma_px : float or None
        Prior σ of u0 about the sensor centre, px (``"u0_prior"`` only).
    """

    name: str = DEFAULT
    u0_sigma_px: float | None = None

    def __post_init__(self):
        if self.name not in NAMES:
            raise InputError(f"unknown parametrisation {self.name!r}; choose one of "
                             f"{', '.join(NAMES)} (u0_prior[:SIGMA_PX])")
        if self.name == "u0_prior":
            s = DEFAULT_U0_SIGMA_PX if self.u0_sigma_px is None else float(self.u0_sigma_px)
            if not (math.isfinite(s) and s > 0):
                raise InputError(f"u0 prior sigma must be finite and > 0 px, got {s}")
            object.__setattr__(self, "u0_sigma_px", s)
        elif self.u0_sigma_px is not None:
            raise InputError(f"parametrisation {self.name!r} takes no u0 sigma")

    @property
    def is_default(self) -> bool:
        return self.name == DEFAULT

    @property
    def has_prior(self) -> bool:
        return self.name == "u0_prior"

    def fixed(self) -> dict:
        """``{parameter index (PARAM_NAMES order): held value}``."""
        return {K0: 0.0} if self.name == "fix_k0" else {}

    def priors(self, width_px: int, sigma_px: float) -> list:
        """``[(parameter index, centre, weight)]``: prior residual ``weight·(p[i] − centre)``.

        ``weight = sigma_px / u0_sigma_px`` puts the prior row on the pixel
        residuals' scale (both are then divided by the same σ).
        """
        if not self.has_prior:
            return []
        if not (math.isfinite(sigma_px) and sigma_px > 0):
            raise InputError(f"a u0 prior needs the pixel noise sigma > 0, got {sigma_px}")
        return [(U0, 0.5 * (width_px - 1), sigma_px / self.u0_sigma_px)]

    def reduced(self, q0, width_px: int, sigma_px: float, sign: int) -> Reduced:
        """The :class:`Reduced` problem of one camera (``q0`` its (8,) start, PARAM_NAMES)."""
        return Reduced(q0, self.fixed(), self.priors(width_px, sigma_px),
                       centre_sign=sign if self.name == "centre" else None)

    def label(self) -> str:
        """The name as :func:`parse` reads it (``"u0_prior:20"``)."""
        return f"u0_prior:{self.u0_sigma_px:g}" if self.has_prior else self.name

    def to_dict(self) -> dict:
        return {"name": self.name, "u0_sigma_px": self.u0_sigma_px}


def parse(spec) -> Parametrisation:
    """A :class:`Parametrisation` from itself, None (Eq. 14) or a name ``"u0_prior:SIGMA"``."""
    if spec is None:
        return Parametrisation()
    if isinstance(spec, Parametrisation):
        return spec
    if not isinstance(spec, str):
        raise InputError(f"parametrisation must be a name, got {type(spec).__name__}")
    name, sep, sigma = spec.partition(":")
    if not sep:
        return Parametrisation(name)
    if name != "u0_prior":
        raise InputError(f"parametrisation {name!r} takes no ':' value")
    try:
        return Parametrisation(name, float(sigma))
    except ValueError:
        raise InputError(f"u0 prior sigma must be a number of px, got {sigma!r}") from None


def from_dict(d) -> Parametrisation:
    """Inverse of :meth:`Parametrisation.to_dict` (a model file's fit_info entry)."""
    if not hasattr(d, "get"):
        raise InputError("parametrisation entry must be an object")
    return Parametrisation(d.get("name", DEFAULT), d.get("u0_sigma_px"))


def of_model(model) -> Parametrisation:
    """The parametrisation a StereoModel was fitted with (Eq. 14 when none is recorded)."""
    d = model.fit_info.get("parametrisation")
    return Parametrisation() if d is None else from_dict(d)


def _pose_matrix(theta, g):
    """A of ``docs/conventions.md`` (``(X_c, Z_c) = A (X_w, Y_w) + t``) and dA/dθ."""
    s, c = math.sin(theta), math.cos(theta)
    return np.array([[-s, c], [g * c, g * s]]), np.array([[-c, -s], [-g * s, g * c]])


class Reduced:
    """A least-squares problem on a subset of a full vector's unknowns, plus prior rows.

    The unknowns ``z`` are the free entries of ``v``, which is the full vector ``q``
    except that with ``centre_sign`` entries 3, 4 hold the projection centre ``C``
    (mm, world) instead of ``t = (tx, tz)`` (entries 2–4 of camera 1: θ, t):
    ``t = −A(θ) C`` (Eq. 2 at the centre, where X_c = Z_c = 0).

    Parameters
    ----------
    q0 : ndarray, shape (n,)
        Full start vector; the ``fixed`` entries are overwritten by their values.
    fixed : dict
        ``{index: value}`` of entries held.
    priors : list of (int, float, float)
        ``(index, centre, weight)``: residual rows ``weight·(q[index] − centre)``.
    centre_sign : int, optional
        Sign g of Eq. 2 of the camera whose centre replaces ``t`` (None: no change).
    """

    def __init__(self, q0, fixed: dict, priors: list, centre_sign=None):
        self.template = np.array(q0, dtype=float)
        self.g = centre_sign
        if self.g is not None:
            A, _ = _pose_matrix(self.template[THETA], self.g)
            self.template[TX:TX + 2] = -np.linalg.solve(A, self.template[TX:TX + 2])
        for i, v in fixed.items():
            self.template[i] = v
        self.free = np.array([i not in fixed for i in range(self.template.size)])
        pos = np.cumsum(self.free) - 1             # column of each free entry in z
        self.priors = [(i, c, w, int(pos[i])) for i, c, w in priors]
        if any(i in fixed for i, *_ in priors):
            raise InputError("a prior on a fixed parameter")

    def start(self) -> np.ndarray:
        return self.template[self.free]

    def full(self, z) -> np.ndarray:
        """The full vector ``q`` (t, not C) of the unknowns ``z``."""
        q = self.template.copy()
        q[self.free] = z
        if self.g is not None:
            A, _ = _pose_matrix(q[THETA], self.g)
            q[TX:TX + 2] = -A @ q[TX:TX + 2]
        return q

    def residuals(self, q, r) -> np.ndarray:
        """Data residuals ``r`` (m,) and the prior rows, shape (m + n_priors,)."""
        return np.concatenate([r, [w * (q[i] - c) for i, c, w, _ in self.priors]])

    def jacobian(self, J, z=None) -> np.ndarray:
        """∂/∂z of :meth:`residuals` at ``z`` (needed with a centre), from the full
        ``J = ∂r/∂q`` (m, n): shape (m + n_priors, n_free)."""
        if self.g is not None:          # chain rule through t = −A(θ) C
            v = self.template.copy()
            v[self.free] = z
            A, dA = _pose_matrix(v[THETA], self.g)
            J = J.copy()
            J_t = J[:, TX:TX + 2].copy()
            J[:, THETA] += J_t @ (-dA @ v[TX:TX + 2])
            J[:, TX:TX + 2] = J_t @ -A
        Jz = np.zeros((J.shape[0] + len(self.priors), int(self.free.sum())))
        Jz[:J.shape[0]] = J[:, self.free]
        for k, (_, _, w, col) in enumerate(self.priors):
            Jz[J.shape[0] + k, col] = w
        return Jz


def covariance(par: Parametrisation, J, r, sigma_px=None, width_px: int = DEFAULT_WIDTH_PX):
    """Parameter covariance of one camera under ``par`` (Eq. 14's, generalised).

    Parameters
    ----------
    J : ndarray, shape (N, 8)
        ∂u/∂p at the optimum (all 8 parameters).
    r : ndarray, shape (N,)
        Pixel residuals at the optimum.
    sigma_px : float, optional
        Known pixel noise; default ``σ̂² = SSR / (N − n_free)``.

    Returns
    -------
    C : ndarray, shape (8, 8)
        Fixed parameters have zero rows and columns; with a prior, the
        posterior ``σ² (JᵀJ + w² e eᵀ)⁻¹``.
    sigma_px : float
    """
    if not par.fixed() and not par.has_prior:      # Eq. 14, or a bijection of its unknowns
        return unc.parameter_covariance(J, r, sigma_px=sigma_px)
    red = Reduced(np.zeros(N_PARAMS), par.fixed(), [])
    n_free = int(red.free.sum())
    if sigma_px is None:
        r = np.asarray(r, dtype=float)
        if r.size <= n_free:
            raise InputError(f"cannot estimate sigma from {r.size} points and {n_free} parameters")
        sigma_px = float(np.sqrt(r @ r / (r.size - n_free)))
    red = Reduced(np.zeros(N_PARAMS), par.fixed(), par.priors(width_px, max(sigma_px, 1e-300)))
    Cz, s = unc.parameter_covariance(red.jacobian(np.asarray(J, dtype=float)), None,
                                     sigma_px=sigma_px)
    C = np.zeros((N_PARAMS, N_PARAMS))
    C[np.ix_(red.free, red.free)] = Cz
    return C, s


def joint_reduced(par: Parametrisation, q0, fixed_baseline: bool, width_px: int,
                  sigma_px) -> Reduced:
    """:class:`Reduced` of the joint vector of Eq. 15 (``calib.refine.refine_stereo``).

    Camera 1's parameters are entries 0–7; camera 2's α, u0 are 8, 9 and its k0..k2
    follow φ and T (13–15, or 12–14 with a fixed baseline). ``sigma_px`` (2,)
    weights each camera's prior rows.
    """
    kc = 12 if fixed_baseline else 13
    cam2 = {0: 8, 1: 9, 5: kc, 6: kc + 1, 7: kc + 2}
    fixed = {}
    for i, v in par.fixed().items():
        fixed[i], fixed[cam2[i]] = v, v
    priors = []
    if par.has_prior:
        for cid, s in ((1, sigma_px[0]), (2, sigma_px[1])):
            for i, c, w in par.priors(width_px, max(float(s), 1e-12)):
                priors.append((i if cid == 1 else cam2[i], c, w))
    return Reduced(q0, fixed, priors, centre_sign=1 if par.name == "centre" else None)
