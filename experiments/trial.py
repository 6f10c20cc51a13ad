"""One trial: calibrate both methods on one data set and score them on Table 2's points.

SYNOPSIS::

    data = trial.analytic_data(cameras, sigma_px=0.43, seed=1, point=0, trial=0)
    rows, points, models = trial.evaluate(data, cameras)
    models[("wang2022", False)]                      # one model per arm

A trial's data (:class:`TrialData`) comes either from exact projection plus
Gaussian noise (:func:`analytic_data`) or from rendered, detected line images
(``experiments.rendered.rendered_data``); :func:`evaluate` treats both alike.

**Arms.** An arm is ``(method, corrected)``. Every method is evaluated uncorrected;
when the data carry an :class:`calib.lasers.Illumination` (the bias correction's
inputs as the *user* supplies them, which may differ from the truth that rendered
the data) and the ``targets`` (every rod of every placement), each method is also
evaluated with the detection-bias correction (:mod:`calib.bias_correction`):
calibrated with ``correct_bias=True`` and its test pairs measured with
``measure_corrected``. Rendered data carry the rig's own illumination by default;
analytic data carry none (they have no bias) unless asked.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from calib.errors import LinescanError
from calib.model import project

from . import metrics, protocol, seeds


@dataclass(frozen=True)
class TrialData:
    """Everything one trial needs to calibrate and measure.

    Attributes
    ----------
    data : {"analytic", "rendered"}
    obs : dict
        Method name → calibration observations table (``docs/conventions.md``),
        each under that method's own protocol.
    u_test_px : (ndarray, ndarray)
        Observed pixel pair of each test point, shape (M,) each, px; NaN where
        a rod was not detected.
    points_mm : ndarray, shape (M, 2)
        True test points, mm.
    sigma_px : float or None
        Known pixel noise σ (analytic data), or None: then the covariance and
        the predicted σ use each model's own residual estimate.
    detection_rms_px : float
        RMS of (observed − true) u over the calibration observations of
        ``wang2022`` — the equivalent detection σ of this trial's data.
    extra : dict
        Data-specific scalars carried into the results rows.
    aux : dict
        Anything else for the reports (line profiles, say); not in the rows.
    illumination : calib.lasers.Illumination or None
        What the bias correction is told (lasers, rod diameter, PSF, estimator);
        None: no corrected arm.
    targets : dict or None
        Method → ``translation, rod, X_w, Y_w`` of every rod that stood in each
        placement (rods the detector dropped still shade the others); None: no
        corrected arm.
    points_map_mm : ndarray, shape (M, 2), or None
        The map coordinates of the test points (what the paper scores against); None:
        ``points_mm`` (a rig without tolerances: the rods stand on their map points).
    true_cameras : (CameraParams, CameraParams) or None
        The cameras as built (:mod:`sim.as_built`), for the parameter errors; None: the
        ``true_cameras`` given to :func:`evaluate`.
    placement_sigma_mm : float or None
        What a placement-estimating method (``wang2022p``) is told of the map's tolerance.
    """

    data: str
    obs: dict
    u_test_px: tuple
    points_mm: np.ndarray
    sigma_px: float | None
    detection_rms_px: float
    extra: dict = field(default_factory=dict)
    aux: dict = field(default_factory=dict)
    illumination: object = None
    targets: dict | None = None
    points_map_mm: np.ndarray | None = None
    true_cameras: tuple | None = None
    #: The map's placement tolerance the placement-estimating methods are told, mm
    #: (``calibrate(placement_sigma_mm=...)``); None: their default.
    placement_sigma_mm: float | None = None

    @property
    def can_correct(self) -> bool:
        """True when the corrected arm can run (illumination and targets present)."""
        return self.illumination is not None and self.targets is not None


def analytic_data(cameras, sigma_px: float, seed: int, point: int, trial: int,
                  n_translations: int = protocol.N_TRANSLATIONS,
                  points_mm=protocol.TEST_POINTS_MM, illumination=None,
                  placements=None, rig=None, placement_mm: float = 0.0,
                  placement_rot_deg: float = 0.0) -> TrialData:
    """Analytic trial data: exact projection (Eq. 2, 7, 8) plus i.i.d. N(0, σ²) px.

    The two methods see independent calibration noise (different rods) but the
    same noisy test pairs, as they would measure the same test images.
    ``illumination`` (a :class:`calib.lasers.Illumination`) adds the corrected arm;
    analytic data have no detection bias, so it then measures what a correction
    applied to bias-free data costs. ``placements`` (``translation, rod, X_w, Y_w``, a
    rig's ``target.positions()``) replaces wang2022's zigzag target (then
    ``n_translations`` is ignored).

    ``rig`` (a :class:`calib.rig.Rig` whose cameras are ``cameras``) honours its
    ``[tolerances]`` exactly as rendered data do: the trial's rig as built
    (:func:`sim.as_built.draw`, the trial's ``as_built`` stream) projects where the
    viewing plane cuts the as-built rods (:func:`sim.as_built.cut_points`) through the
    as-built cameras, and those cut points are the truth; the observations, the
    correction's ``targets`` and ``points_map_mm`` hold the map coordinates the user
    knows, and ``illumination="known"`` is the user's measured one
    (:attr:`sim.as_built.AsBuilt.known`). All tolerances zero: the same bits as without
    ``rig``.

    ``placement_mm``, ``placement_rot_deg``: shorthand for ``rig`` (default: the default
    rig, whose cameras must be ``cameras``) with ``[tolerances] map_placement_mm`` and
    ``map_placement_rot_deg`` set to them: each placement of each protocol stands off its
    map by a rigid motion of that σ (:meth:`sim.as_built.AsBuilt.place`); ``extra`` gets
    ``placement_mm``, and ``aux["placement_true"][method]`` each translation's true
    offset (``translation, dx_mm, dy_mm``: the mean displacement of its rods). A method
    that shares another's data (:data:`experiments.protocol.DATA_METHOD`) gets that
    method's very observations.
    """
    from calib import methods, synthetic

    target = (synthetic.target_points(n_translations=n_translations) if placements is None
              else placements)
    pos = {m: methods.calibration_method(m).calibration_points(target)
           for m in protocol.DATA_METHODS}
    if placement_mm > 0 or placement_rot_deg > 0:
        rig = _with_placement(rig, placement_mm, placement_rot_deg)
    ab = None if rig is None else _draw(rig, cameras, seed, point, trial)
    true_cams = cameras if ab is None else ab.rig.cameras
    P_test = np.asarray(points_mm, float)
    obs, u_true, offsets = {}, {}, {}
    for m in protocol.DATA_METHODS:
        built = pos[m] if ab is None else ab.place(pos[m], m)
        offsets[m] = _mean_offsets(pos[m], built if ab is not None else None)
        seen = pos[m] if ab is None else _cut(ab, built)
        o = synthetic.observe(true_cams, seen, sigma_px=sigma_px,
                              rng=seeds.rng(seed, point, trial, f"calib_{m}"))
        u_true[m] = np.concatenate([project(c, seen["X_w"].to_numpy(float),
                                            seen["Y_w"].to_numpy(float)) for c in true_cams])
        o["X_w"] = np.tile(pos[m]["X_w"].to_numpy(float), len(true_cams))
        o["Y_w"] = np.tile(pos[m]["Y_w"].to_numpy(float), len(true_cams))
        obs[m] = o
    if ab is not None:
        P_test = _cut(ab, ab.test_rods(points_mm))[["X_w", "Y_w"]].to_numpy(float)
        if isinstance(illumination, str) and illumination == "known":
            from calib.lasers import illumination_from_rig
            illumination = illumination_from_rig(ab.known)
    u1, u2 = protocol.analytic_test_pixels(true_cams, P_test, sigma_px,
                                           seeds.rng(seed, point, trial, "test"))
    m0 = protocol.METHODS[0]
    det = detection_rms(true_cams, obs[m0], u_true[m0])
    tol = 0.0 if rig is None else rig.tolerances.map_placement_mm
    obs = {m: obs[protocol.DATA_METHOD[m]] for m in protocol.METHODS}
    pos = {m: pos[protocol.DATA_METHOD[m]] for m in protocol.METHODS}
    targets = None if illumination is None else pos
    extra = {"placement_mm": float(tol)} if tol else {}
    return TrialData("analytic", obs, (u1, u2), P_test, float(sigma_px),
                     det, extra=extra, aux={"placement_true": offsets},
                     illumination=illumination, targets=targets,
                     points_map_mm=np.asarray(points_mm, float),
                     true_cameras=None if ab is None else tuple(true_cams),
                     placement_sigma_mm=float(tol) if tol else None)


def _with_placement(rig, placement_mm: float, placement_rot_deg: float):
    """``rig`` (default: the default rig) with the map placement tolerances set."""
    from calib.rig import load_rig

    base = load_rig() if rig is None else rig
    return base.with_overrides({"tolerances": {"map_placement_mm": float(placement_mm),
                                               "map_placement_rot_deg": float(placement_rot_deg)}})


def _mean_offsets(map_pos: pd.DataFrame, built: pd.DataFrame | None) -> pd.DataFrame:
    """Per translation, the mean displacement of its rods from the map, mm (``built``
    None: the rods stand on the map, every offset 0)."""
    if built is None:                           # what the groupby gives, without its ~6 ms
        t = np.unique(map_pos["translation"].to_numpy())
        return pd.DataFrame({"translation": t, "dx_mm": np.zeros(t.size),
                             "dy_mm": np.zeros(t.size)})
    d = built[["X_w", "Y_w"]].to_numpy(float) - map_pos[["X_w", "Y_w"]].to_numpy(float)
    df = pd.DataFrame({"translation": map_pos["translation"].to_numpy(),
                       "dx_mm": d[:, 0], "dy_mm": d[:, 1]})
    return df.groupby("translation", sort=True, as_index=False).mean()


def _draw(rig, cameras, seed, point, trial):
    """The trial's rig as built (:func:`sim.as_built.draw`, ``as_built`` stream)."""
    from calib.errors import InputError
    from sim.as_built import draw

    if tuple(cameras) != tuple(rig.cameras):
        raise InputError("analytic_data: the cameras given must be the rig's own (the design "
                         "cameras the rig as built is drawn around)")
    return draw(rig, seeds.seed_sequence(seed, point, trial, "as_built"))


def _cut(ab, built: pd.DataFrame) -> pd.DataFrame:
    """``built`` with ``X_w, Y_w`` replaced by where the viewing plane cuts each rod."""
    from sim.as_built import cut_points

    P = cut_points(ab.rig, built)
    return built[["translation", "rod"]].assign(X_w=P[:, 0], Y_w=P[:, 1])


def detection_rms(cameras, obs: pd.DataFrame, u_true=None) -> float:
    """RMS of observed − true u over an observations table, px (the equivalent σ)."""
    if u_true is None:
        u_true = np.empty(len(obs))
        for cam in cameras:
            m = (obs["camera"] == cam.id).to_numpy()
            u_true[m] = project(cam, obs["X_w"].to_numpy()[m], obs["Y_w"].to_numpy()[m])
    r = obs["u"].to_numpy(float) - np.asarray(u_true, float)
    r = r[np.isfinite(r)]
    return float(np.sqrt(np.mean(r ** 2))) if r.size else float("nan")


def default_arms(data: TrialData) -> tuple:
    """The ``corrected`` values :func:`evaluate` runs by default: ``(False, True)`` when
    the data can be corrected (:attr:`TrialData.can_correct`), else ``(False,)``."""
    return (False, True) if data.can_correct else (False,)


def arms(methods=protocol.METHODS, corrected=(False, True)) -> list:
    """``[(method, corrected), ...]`` in report order: uncorrected first, per method."""
    return [(m, c) for c in corrected for m in methods]


def arm_label(method: str, corrected: bool) -> str:
    """``"wang2022"`` or ``"wang2022 corrected"``: an arm's name in tables and figures."""
    return f"{method} corrected" if corrected else method


def _calibrate_arm(data: TrialData, method: str, corrected: bool):
    from calib.methods import get
    from calib.stereo import calibrate

    kw = {}
    if get(method).placement_of is not None and data.placement_sigma_mm is not None:
        kw["placement_sigma_mm"] = data.placement_sigma_mm
    if not corrected:
        return calibrate(data.obs[method], method=method, sigma_px=data.sigma_px, **kw)
    return calibrate(data.obs[method], method=method, sigma_px=data.sigma_px, correct_bias=True,
                     rig=data.illumination, targets=data.targets[method], **kw)


def evaluate(data: TrialData, true_cameras, corrected=None):
    """Calibrate each method on its own observations and score it on the test points,
    per arm ``(method, corrected)``.

    Parameters
    ----------
    data : TrialData
    true_cameras : (CameraParams, CameraParams)
    corrected : sequence of bool, optional
        Which arms to run per method: ``(False,)``, ``(True,)`` or ``(False, True)``;
        default :func:`default_arms`. ``True`` needs :attr:`TrialData.can_correct`.

    Returns
    -------
    rows : list of dict
        One per arm: ``method``, ``corrected`` (bool), ``data``, ``status`` ("ok", or
        the error class when calibration or measuring failed — its metrics are then
        NaN and ``detail`` holds the message), the fields of
        :func:`experiments.metrics.summarise`, ``bias_iterations`` (re-calibrations of
        the correction loop; 0 uncorrected), ``detection_rms_px``, ``sigma_px`` and
        ``data.extra``.
    points : pandas.DataFrame
        Table 2's long format (:data:`experiments.metrics.TABLE2_COLUMNS`) plus
        ``corrected``, for every arm that calibrated.
    models : dict
        ``(method, corrected)`` → ``StereoModel`` (absent where calibration failed).
    """
    from calib.errors import InputError

    corrected = default_arms(data) if corrected is None else tuple(bool(c) for c in corrected)
    true_cameras = true_cameras if data.true_cameras is None else data.true_cameras
    if any(corrected) and not data.can_correct:
        raise InputError("the corrected arm needs the trial's illumination and targets")
    rows, pts, models = [], [], {}
    for method, corr in arms(protocol.METHODS, corrected):
        base = {"method": method, "corrected": corr, "data": data.data,
                "detection_rms_px": data.detection_rms_px,
                "sigma_px": np.nan if data.sigma_px is None else data.sigma_px, **data.extra}
        try:
            model = _calibrate_arm(data, method, corr)
            sigma = data.sigma_px if data.sigma_px is not None else tuple(model.sigma_px)
            p = metrics.measure_points(model, *data.u_test_px, data.points_mm, sigma,
                                       corrected=corr, points_map_mm=data.points_map_mm)
        except LinescanError as exc:
            rows.append({**base, "status": type(exc).__name__, "detail": str(exc)})
            continue
        models[(method, corr)] = model
        pts.append(p.assign(corrected=corr))
        it = model.fit_info.get("bias_correction", {}).get("iterations", 0) if corr else 0
        rows.append({**base, "status": "ok", "bias_iterations": int(it),
                     **metrics.summarise(model, p, true_cameras)})
    points = pd.concat(pts, ignore_index=True) if pts else pd.DataFrame(
        columns=[*metrics.TABLE2_COLUMNS, "corrected"])
    return rows, points, models
