"""Rendered, evaluated trials of :mod:`experiments.reproduce`, here or in worker processes.

SYNOPSIS::

    from experiments import trial_pool
    for data, (rows, points, models) in trial_pool.evaluated_trials(
            None, None, 20220621, [(None, 0), (None, 1)], workers=2):
        ...

Each job ``(overrides, trial)`` renders, detects and calibrates every arm of one trial
(:func:`evaluated_trial`); results come back in job order. With ``workers > 1`` the jobs
run in that many processes with one Dr.Jit thread each, so that the rendering-side Python
(noise, detection) and the calibrations run in parallel too. Results do not depend on the
worker count: each trial's data depends on its seeds only, and renders are bitwise the same
for any Dr.Jit thread count (``docs/rendering.md``).
"""

from __future__ import annotations

import numpy as np

from . import trial


def rendered_trial(rig_path, spp, seed: int, t: int, threads: int | None = None,
                   overrides: dict | None = None):
    """Trial ``t``'s rendered data (:func:`experiments.rendered.rendered_data`, render seed
    per trial, profiles kept) of the rig ``rig_path`` + ``overrides`` (a layout)."""
    from . import rendered

    return rendered.rendered_data(rendered.load_rig(rig_path, overrides), spp=spp, seed=seed,
                                  point=0, trial=t, keep_profiles=True, vary_render_seed=True,
                                  threads=threads)


def evaluated_trial(rig_path, spp, seed: int, t: int, overrides: dict | None = None):
    """:func:`rendered_trial` and its :func:`experiments.trial.evaluate` against the rig's
    own cameras, in one call: what each worker computes. Returns
    ``(data, (rows, points, None))``: the models (frozen mappings inside) do not pickle;
    the caller refits the one trial it shows.

    ``(rows, points)`` are cached (:mod:`experiments.result_cache`: the key holds the rig,
    ``spp``, ``seed``, ``t``, the renderer's variant and the code), so that a second run of
    the same reproduction reads them instead of calibrating every arm again."""
    from sim.mitsuba_env import choose_variant

    from . import rendered, result_cache

    rig = rendered.load_rig(rig_path, overrides)
    d = rendered_trial(rig_path, spp, seed, t, overrides=overrides)
    parts = {"rig": rig.to_dict(), "spp": None if spp is None else int(spp), "seed": int(seed),
             "trial": int(t), "variant": choose_variant(None)}
    rows, points = result_cache.cached("evaluated-trial", parts,
                                       lambda: trial.evaluate(d, rig.cameras)[:2],
                                       encode=result_cache.encode_trial,
                                       decode=result_cache.decode_trial)
    return d, (rows, points, None)


def compile_kernels(rig_path=None) -> None:
    """Compile the numba kernels of a trial's evaluation here, or load them from numba's
    cache, by evaluating one analytic trial of the rig ``rig_path`` with every arm
    (:func:`experiments.trial.evaluate`, the corrected ones included: σ = 0.1 px, our
    choice, any σ at which every arm calibrates does), and the sensor noise's
    (:func:`sim.noise.apply_sensor` of a tiny frame). Forked workers then inherit them,
    instead of each compiling its own: about 8 s of CPU per process on a fresh clone,
    ~0.5 s here once they are in numba's cache. Only serial kernels run (the parallel
    triangulation kernel starts at :data:`calib.triangulate.PARALLEL_MIN` pairs), so no
    numba thread pool is started before the fork. The two largest kernels compile
    meanwhile in a forked helper process (:func:`_start_helper`), on the core that would
    otherwise wait, into numba's cache: the compiled detector, which this process then
    loads from there (where caching is off, it compiles it again), and the parallel
    triangulation kernel, which it does not load (the helper runs it; ``measure`` of many
    pairs and the tests find it in the cache). A rig this cannot evaluate is left to the
    workers, which compile what they need as before."""
    from calib.errors import LinescanError
    from calib.lasers import illumination_from_rig

    from . import rendered

    try:
        rig = rendered.load_rig(rig_path)
    except LinescanError:
        return
    helper = _start_helper(rig.cameras)       # two kernels on the other core meanwhile
    try:
        for step in (lambda: _compile_direct(rig, detector=helper is None),
                     lambda: _compile_triangulation(rig.cameras),
                     lambda: trial.evaluate(trial.analytic_data(
                         rig.cameras, 0.1, 0, 0, 0, placements=rig.target.positions(),
                         illumination=illumination_from_rig(rig)), rig.cameras)):
            try:          # (a matte rig's evaluation does not run the detector)
                step()
            except LinescanError:
                pass
    finally:
        if helper is not None:                # its kernels are then in numba's cache
            helper.join()
    _compile_detector()                       # here too: loaded from the cache, or compiled


def _compile_direct(rig, detector: bool = True) -> None:
    # kernels a trial runs, called here directly (each normalises its arguments, so these
    # calls compile the specialisation a trial uses): the sensor noise, the Eq. 7
    # projection, the lens inversion, the detector's rod alignment (in order, for a shift,
    # under a shift and a scale), the compiled detector on a predicted line (unless
    # ``detector`` is False: the helper compiles it) and the glossy lobe's shading (a metal
    # finish of GGX 0.5: any glossy finish compiles the same)
    import dataclasses

    from calib import lens
    from calib.detector_params import DEFAULT_DETECTOR
    from calib.lasers import illumination_from_rig
    from calib.projection import project
    from calib.rod_alignment import affine_alignments, align_in_order, shift_alignment
    from calib.rod_radiance import surface_samples
    from calib.rod_surface import RodSurface
    from sim.noise import apply_sensor

    apply_sensor(np.zeros(8), rig.sensor, np.random.default_rng(0), kernels=True)
    cam = rig.cameras[0]
    project(cam, [0.0], [1000.0])
    lens.undistort(cam, [cam.u0_px], lens.eq7_coeffs(cam.k))
    align_in_order(np.zeros(2), np.zeros(2), 1.0)
    shift_alignment(np.zeros(2), np.zeros(2), 1.0)
    affine_alignments(np.array([0.0, 10.0]), np.array([0.0, 10.0]), 3.0, DEFAULT_DETECTOR)
    if detector:
        _compile_detector()
    ill = dataclasses.replace(illumination_from_rig(rig), surface=RodSurface(
        "metal", 0.5, (2.9,) * 3, (3.0,) * 3))
    surface_samples(cam, [0.0, 30.0], [1000.0, 1000.0], ill)


def _compile_detector() -> None:
    # the compiled detector on a predicted line (calib.line_kernel; the largest kernel,
    # ~12-15 s of a cold compile)
    from calib.detector_params import DEFAULT_DETECTOR
    from calib.line_kernel import line_spots

    line_spots(np.zeros(8), np.zeros(1), np.zeros(1), DEFAULT_DETECTOR)


def _start_helper(cameras):
    # a forked process that compiles the compiled detector and the parallel triangulation
    # kernel (~40 % of a cold compile) into numba's cache while this one compiles the
    # others; None where fork is not available or Dr.Jit runs here (its threads do not
    # survive a fork)
    import multiprocessing
    import sys

    if ("drjit" in sys.modules or "fork" not in multiprocessing.get_all_start_methods()
            or multiprocessing.current_process().daemon):     # a daemon may not fork one
        return None
    p = multiprocessing.get_context("fork").Process(target=_compile_in_helper,
                                                    args=(tuple(cameras),), daemon=True)
    p.start()
    return p


def _compile_in_helper(cameras) -> None:
    from calib.errors import LinescanError
    from calib.triangulate import PARALLEL_MIN, triangulate

    c1, c2 = cameras
    _compile_detector()
    try:                   # the parallel kernel: PARALLEL_MIN pairs (its thread pool is ours)
        triangulate(c1, c2, np.full(PARALLEL_MIN, c1.u0_px), np.full(PARALLEL_MIN, c2.u0_px),
                    on_invalid="nan")
    except LinescanError:
        pass


def _compile_triangulation(cameras) -> None:
    # the serial triangulation kernel and the lens-polynomial projection
    from calib import lens
    from calib.projection import project
    from calib.triangulate import triangulate

    c1, c2 = cameras
    triangulate(c1, c2, [c1.u0_px], [c2.u0_px], on_invalid="nan")
    project(c1, [0.0], [1000.0], lens_coeffs=lens.eq7_coeffs(c1.k))


def _init_worker(threads: int) -> None:
    # once per worker process: its share of the cores for Dr.Jit
    from . import rendered
    rendered.set_render_threads(threads)


def evaluated_trials(rig_path, spp, seed, jobs: list, workers: int):
    """:func:`evaluated_trial` of each of ``jobs`` = ``[(overrides, trial), ...]``, yielded
    in that order: in this process (``workers == 1``, Dr.Jit on every core) or in
    ``workers`` processes with one Dr.Jit thread each. Every job is submitted at once, so
    the workers go on while the caller works on the results it has."""
    if workers <= 1:
        for ov, t in jobs:
            yield evaluated_trial(rig_path, spp, seed, t, ov)
        return
    import multiprocessing
    import sys

    from calib.workers import process_pool

    # fork (workers inherit the imports and the compiled kernels: seconds saved per worker)
    # only while this process has not started Dr.Jit, whose thread pool does not survive a
    # fork; else spawn
    fork_ok = "drjit" not in sys.modules and "fork" in multiprocessing.get_all_start_methods()
    if fork_ok:
        compile_kernels(rig_path)
        fork_ok = "drjit" not in sys.modules
    ctx = multiprocessing.get_context("fork" if fork_ok else "spawn")
    if fork_ok:                # what every worker needs, imported once here (no Dr.Jit yet)
        import calib.rod_matching  # noqa: F401
        import calib.stereo  # noqa: F401
        import sim.render  # noqa: F401
        import sim.truth  # noqa: F401
    with process_pool(workers, start_method=ctx.get_start_method(), initializer=_init_worker,
                      initargs=(1,)) as ex:          # workers end with this process
        futures = [ex.submit(evaluated_trial, rig_path, spp, seed, t, ov) for ov, t in jobs]
        for fut in futures:
            yield fut.result()


def default_workers(trials: int) -> int:
    """Worker processes for rendered trials: one per core, at most one per trial."""
    import os

    return max(1, min(int(trials), os.cpu_count() or 1))


__all__ = ["evaluated_trials", "evaluated_trial", "rendered_trial", "default_workers",
           "compile_kernels"]
