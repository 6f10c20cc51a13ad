"""Rendered trial data: render, add sensor noise, detect, for both protocols and the test points.

SYNOPSIS::

    from experiments import rendered
    rig = rendered.load_rig()
    data = rendered.rendered_data(rig, spp=64, seed=1, point=0, trial=0)   # a TrialData

Per trial, in memory (the functions ``linescan render`` and ``linescan detect`` call
per image, without the lossless PNG round trip):

1. radiance lines from :func:`sim.render.render_lines` (cached on disk) of the
   n translations of the 8-rod target (wang2022), one rod at each of the 15
   special locations (ma2014) and one rod at each of Table 2's 21 points;
2. sensor noise (:func:`sim.noise.apply_sensor`) drawn from the trial's own
   ``sensor`` stream, so trials differ in their sensor noise;
3. rod centres by :func:`calib.rod_matching.detect_rods`, the per-image function of
   ``linescan detect`` (``detect_directory``), with the rig's nominal cameras for the
   predicted order, occlusions and hump grouping; saturated or ambiguous rods are left
   out, as there. Only the PNG round trip is skipped, which is lossless (uint16).

With ``vary_render_seed`` (sweeps' default: config key ``vary_render_seed``, and
``linescan reproduce``) the renderer's Monte Carlo seed is drawn per trial, so the
spread over trials also holds what changes between renderings (Monte Carlo noise,
and through it which rods the detector flags and drops) — the larger part
(docs/findings.md). Without it the seed is one per run (``render`` stream of trial 0,
point 0), so that the cache serves every trial of the same geometry and the spread
over trials is the sensor noise's alone.
Dr.Jit's thread count is an explicit argument (``threads``), set once per worker
process by :func:`set_render_threads`; it is not part of the render-cache key.
"""

from __future__ import annotations

import functools
import hashlib
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from calib import methods

from . import protocol, seeds
from .trial import TrialData, detection_rms


def load_rig(path=None, overrides=None):
    """The rig (``scenes/default.toml`` + optional file + overrides)."""
    from calib.rig import load_rig as _load

    return _load(path, overrides)


def render_seed_for(seed: int, point: int, trial: int, vary_render_seed: bool = False) -> int:
    """The renderer's Monte Carlo seed of a trial: the ``render`` stream of this point and
    trial when ``vary_render_seed``, else of point 0, trial 0 (one per config; see above)."""
    if vary_render_seed:
        return seeds.int_seed(seed, point, trial, "render")
    return seeds.int_seed(seed, 0, 0, "render")


def set_render_threads(threads: int | None) -> None:
    """Set Dr.Jit's render threads for this process (worker), once, before its renders.

    ``None`` leaves Dr.Jit's own choice (one per core). A worker process that shares the
    cores with others (a sweep's dask workers) asks for 1. Renders do not depend on it
    bitwise for our scenes (``docs/rendering.md``), so the render-cache key does not
    hold it. CUDA variants ignore it (the GPU schedules itself).
    """
    if threads is None:
        return
    threads = int(threads)
    if threads < 1:
        from calib.errors import InputError
        raise InputError(f"render threads must be >= 1, got {threads}")
    from sim.mitsuba_env import configure_llvm_path

    configure_llvm_path()
    import drjit as dr

    if dr.thread_count() != threads:
        dr.set_thread_count(threads)


def worker_threads() -> int | None:
    """Render threads for this process: 1 inside a dask worker (a sweep runs one worker
    process per core), else None (Dr.Jit's default, every core)."""
    try:
        from distributed import get_worker
        get_worker()
    except (ImportError, ValueError):
        return None
    return 1


def detect_u(rig, cam, image, X, Y):
    """Detected u per rod of one image (NaN where missing, saturated or ambiguous).

    The per-image function of ``linescan detect`` (:func:`calib.rod_matching.detect_rods`)
    with the camera and rod diameter the user knows (``rig``, ``cam``: the rig as known,
    its design camera; ``X, Y``: the map coordinates), and the saturation level that
    ``detect_directory`` reads from a render's ``manifest.json``
    (:func:`calib.saturation.clip_level_dn`: the full well or the ADC top).
    """
    from calib.rod_matching import detect_rods, usable_u
    from calib.saturation import clip_level_dn

    with warnings.catch_warnings():      # scipy's notes on flat noise peaks, per image
        warnings.filterwarnings("ignore", message="some peaks have a")
        res = detect_rods(image, cam, X, Y, rod_diameter_mm=rig.target.rod_diameter_mm,
                          saturation_level=clip_level_dn(rig.sensor))
    return usable_u(res)


def _observe_sets(ab, sets, built, render_seed, spp, rng, keep_profiles, speckle_seed=0,
                  label=""):
    """Render the rig as built (``ab.rig``, rods at ``built``), add speckle
    (``rig.optics.speckle``: one pattern per camera and image, from ``speckle_seed`` and the
    set's ``label``) and sensor noise, and detect with what the user knows (``ab.known``;
    ``sets``: the map coordinates); both cameras.

    Returns the observations table (NaN-free), per-image profiles and the
    number of rods that were not detected.
    """
    from sim.noise import apply_sensor
    from sim.render import derive_seed, render_lines
    from sim.speckle import speckled

    rows, profiles, missing = [], [], 0
    # image i of the render is set i (its seed), as the list of arrays it was before
    order = {t: i for i, (t, _) in enumerate(sets)}
    built = built.assign(translation=built["translation"].map(order)).sort_values(
        ["translation", "rod"], kind="stable")
    if ab.is_nominal:
        built = [xy for _, xy in sets]          # the very call of a rig without tolerances
    for cam in ab.known.cameras:
        lines = render_lines(ab.rig, built, cam.id, spp=spp, seed=render_seed)
        for (t, xy), line in zip(sets, lines):
            line = speckled(ab.rig, line, cam.id, derive_seed(speckle_seed, label, cam.id, t))
            img = apply_sensor(line, ab.rig.sensor, rng)
            u = detect_u(ab.known, cam, img, xy[:, 0], xy[:, 1])
            missing += int(np.isnan(u).sum())
            for r in range(len(xy)):
                rows.append((cam.id, t, r, xy[r, 0], xy[r, 1], u[r]))
            if keep_profiles and t == 0:
                profiles.append({"camera": cam.id, "translation": t,
                                 "profile": img.mean(axis=0), "u_detected": u})
    obs = pd.DataFrame(rows, columns=["camera", "translation", "rod", "X_w", "Y_w", "u"])
    return obs, profiles, missing


def _obs_table(rig, sets, u):
    """The observations table of :func:`_observe_sets` from its ``u`` column (rows in the
    same order: camera, then image, then rod)."""
    rows = [(cam.id, t, r, xy[r, 0], xy[r, 1])
            for cam in rig.cameras for t, xy in sets for r in range(len(xy))]
    obs = pd.DataFrame(rows, columns=["camera", "translation", "rod", "X_w", "Y_w"])
    return obs.assign(u=np.asarray(u, float))


def _cached_profiles(rig, sets, obs, rest):
    """The profiles of :func:`_observe_sets` (translation 0, each camera) from a cache
    entry's tail ``rest`` (the profiles, one after the other) and the table's ``u``."""
    out = []
    if not any(t == 0 for t, _ in sets):
        return out
    for cam in rig.cameras:
        sel = (obs["camera"] == cam.id) & (obs["translation"] == 0)
        out.append({"camera": cam.id, "translation": 0, "profile": rest[:cam.width_px],
                    "u_detected": obs.loc[sel, "u"].to_numpy(float)})
        rest = rest[cam.width_px:]
    return out


@functools.lru_cache(maxsize=1)
def source_version() -> str:
    """sha256 (16 hex) of every module of ``calib``, ``sim`` and ``experiments`` and of the
    numerical libraries' versions: what a trial's noise and detection depend on (coarse on
    purpose: any edit of the code invalidates the cached detections)."""
    import numba
    import scipy

    import calib
    import sim

    h = hashlib.sha256(f"numpy {np.__version__} scipy {scipy.__version__} pandas "
                       f"{pd.__version__} numba {numba.__version__}".encode())
    for pkg in (calib, sim, sys.modules[__name__.rpartition(".")[0]]):
        root = Path(pkg.__file__).parent
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root.parent)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def detections_key(cache, rig, all_sets, render_seed: int, spp, sensor_stream,
                   keep_profiles: bool = False) -> str:
    """Cache key of a rendered trial's detected ``u`` (the rig, the rod sets of both
    protocols and the test points, the render seed and spp, the sensor-noise stream
    ``(seed, point, trial)``, whether the profiles are kept, the renderer's variant,
    :func:`source_version`)."""
    from sim.mitsuba_env import choose_variant

    return cache.key(kind="rendered-detections", keep_profiles=bool(keep_profiles),
                     rig=rig.to_dict(),
                     sets=[[(t, xy) for t, xy in sets] for sets in all_sets],
                     render_seed=int(render_seed), spp=None if spp is None else int(spp),
                     sensor_stream=[int(v) for v in sensor_stream],
                     variant=choose_variant(None), source=source_version())


def _sets(positions: pd.DataFrame):
    return [(int(t), g.sort_values("rod")[["X_w", "Y_w"]].to_numpy(float))
            for t, g in positions.groupby("translation", sort=True)]


def rendered_data(rig, spp: int | None, seed: int, point: int, trial: int,
                  points_mm=protocol.TEST_POINTS_MM, keep_profiles: bool = False,
                  vary_render_seed: bool = False, threads: int | None = None,
                  illumination="rig") -> TrialData:
    """One rendered trial: both calibration protocols and the test points, detected.

    Parameters
    ----------
    rig : calib.rig.Rig
        The nominal rig: its ``[tolerances]`` make the trial's rig as built
        (:func:`sim.as_built.draw`, the trial's ``as_built`` stream), which is rendered
        and scores; detection gets the design cameras, the map coordinates and the
        rod diameter as measured (:attr:`sim.as_built.AsBuilt.known`). Its target is
        the wang2022 protocol. Without tolerances the rig as built is ``rig`` itself.
    spp : int or None
        Samples per pixel (None: ``rig.sensor.spp``).
    seed, point, trial : int
        Seeds (:mod:`experiments.seeds`); the sensor noise is per trial.
    points_mm : array, shape (M, 2)
        Test points, mm.
    keep_profiles : bool
        Keep translation 0's row-mean profile per camera (for the figure).
    vary_render_seed : bool
        Draw the renderer's Monte Carlo seed per trial too (``render`` stream of
        this point and trial) instead of once per run: slower (no cache reuse
        between trials), but the spread over trials then includes everything
        that changes from one rendering of the rig to the next.
    threads : int, optional
        Dr.Jit render threads (:func:`set_render_threads`); None keeps the current count.
    illumination : "rig", calib.lasers.Illumination or None
        What the bias correction is told (:class:`experiments.trial.TrialData`):
        ``"rig"`` (default) the lasers, rod diameter and PSF as the user knows them (the
        rig's own without tolerances: a user who measured them exactly); an
        ``Illumination`` of the caller's; None for no corrected arm.

    Returns
    -------
    TrialData
        ``data="rendered"``; ``sigma_px=None`` (covariances from the residuals);
        ``detection_rms_px`` against :func:`sim.truth.ground_truth`;
        ``extra`` = ``n_missing_calib`` (wang2022 + ma2014 rods not detected)
        and ``n_missing_test``; ``illumination`` and ``targets`` (every rod of both
        protocols' placements) for the corrected arm; with ``[tolerances]``,
        ``aux["detection_error"]``: wang2022's table with ``u`` the detection error
        ``u − u_true`` (px; :func:`experiments.corrected_accuracy.random_part_table`).
    """
    from sim.as_built import cut_points, draw
    from sim.truth import ground_truth

    ab = draw(rig, seeds.seed_sequence(seed, point, trial, "as_built"))
    if isinstance(illumination, str) and illumination == "rig":
        from calib.lasers import illumination_from_rig
        illumination = illumination_from_rig(ab.known)

    set_render_threads(threads)
    render_seed = render_seed_for(seed, point, trial, vary_render_seed)
    rng = seeds.rng(seed, point, trial, "sensor")
    speckle_seed = seeds.int_seed(seed, point, trial, "speckle")   # unused when speckle is off
    targets, all_sets, all_built = {}, [], []
    for method in protocol.DATA_METHODS:
        pos = methods.calibration_method(method).calibration_points(rig.target.positions())
        targets[method] = pos[["translation", "rod", "X_w", "Y_w"]].reset_index(drop=True)
        all_sets.append(_sets(pos))
        all_built.append(ab.place(targets[method], method))
    P = np.asarray(points_mm, float)
    test_pos = pd.DataFrame({"translation": np.arange(len(P)), "rod": 0,
                             "X_w": P[:, 0], "Y_w": P[:, 1]})
    test_built = ab.test_rods(P)
    all_sets.append(_sets(test_pos))
    all_built.append(test_built)
    labels = [*protocol.DATA_METHODS, "test"]        # each set's speckle label
    from sim.cache import RenderCache
    cache = RenderCache()
    key = detections_key(cache, rig, all_sets, render_seed, spp, (seed, point, trial),
                         keep_profiles)
    hit = cache.get(key)
    tables, profiles = [], []
    for i, (sets, built, label) in enumerate(zip(all_sets, all_built, labels)):
        if hit is not None:
            n = 2 * sum(len(xy) for _, xy in sets)
            tables.append((_obs_table(rig, sets, hit[:n]), int(np.isnan(hit[:n]).sum())))
            hit = hit[n:]
            continue
        o, prof, m = _observe_sets(ab, sets, built, render_seed, spp, rng,
                                   keep_profiles and i == 0,   # the paper's method: profiles
                                   speckle_seed=speckle_seed, label=label)
        tables.append((o, m))
        profiles += prof
    if hit is not None:
        profiles = _cached_profiles(rig, all_sets[0], tables[0][0], hit) if keep_profiles else []
    else:
        cache.put(key, np.concatenate([o["u"].to_numpy(float) for o, _ in tables]
                                      + [p["profile"] for p in profiles]),
                  what="detected u of a rendered trial, then its profiles")
    obs = {m: o for m, (o, _) in zip(protocol.DATA_METHODS, tables)}
    miss = sum(m for _, m in tables[:-1])
    t_obs, miss_t = tables[-1]
    u1 = t_obs[t_obs["camera"] == 1].sort_values("translation")["u"].to_numpy()
    u2 = t_obs[t_obs["camera"] == 2].sort_values("translation")["u"].to_numpy()
    w = obs["wang2022"]
    truth = ground_truth(ab.rig, all_built[protocol.DATA_METHODS.index("wang2022")])
    truth = w.merge(truth[["camera", "translation", "rod", "u_true"]],
                    on=["camera", "translation", "rod"], how="left")
    det = detection_rms(ab.rig.cameras, truth, truth["u_true"].to_numpy(float))
    if keep_profiles:
        for p in profiles:
            t = truth[(truth["camera"] == p["camera"]) & (truth["translation"] == 0)]
            p["u_true"] = t.sort_values("rod")["u_true"].to_numpy()
    obs = {m: o.dropna(subset=["u"]).reset_index(drop=True) for m, o in obs.items()}
    P_true = P if ab.is_nominal else cut_points(ab.rig, test_built)
    obs = {m: obs[protocol.DATA_METHOD[m]] for m in protocol.METHODS}     # shared data
    targets = {m: targets[protocol.DATA_METHOD[m]] for m in protocol.METHODS}
    aux = {"profiles": profiles} if keep_profiles else {}
    if not ab.is_nominal:     # each trial's rig as built moves the true u: the error, u − u_true
        aux["detection_error"] = truth[["camera", "translation", "rod"]].assign(
            u=truth["u"] - truth["u_true"])
    return TrialData("rendered", obs, (u1, u2), P_true, None, det,
                     extra={"n_missing_calib": miss, "n_missing_test": miss_t}, aux=aux,
                     illumination=illumination,
                     targets=None if illumination is None else targets,
                     points_map_mm=P, true_cameras=tuple(ab.rig.cameras),
                     placement_sigma_mm=rig.tolerances.map_placement_mm or None)
