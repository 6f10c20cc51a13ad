"""Render line images of a rig: data sets, single lines, single rods at test points.

SYNOPSIS::

    from calib.rig import load_rig
    from sim.render import render_dataset, render_lines, render_points
    rig = load_rig()
    render_dataset(rig, "out/render")                  # PNGs, targets/truth CSV, rig/manifest JSON
    L = render_lines(rig, rig.target.positions(), camera_id=1, spp=64, seed=3)  # (7, 2048)
    imgs = render_points(rig, [[0, 0], [250, -300]], spp=256, seed=1)
    imgs[1]                                            # camera 1 radiance, (2, 2048)

Radiance comes from :class:`sim.scene.RigScene` (one scene per rig and settings,
kept for the process: moving rods recompiles nothing); sensor noise from
:func:`sim.noise.apply_sensor`. Every render goes through :class:`sim.cache.RenderCache`.
Seeds: the Mitsuba seed of an image and the generator of its sensor noise are
derived from ``(seed, camera, image index)`` by :func:`derive_seed`, so any image
can be re-rendered alone and gives the same bits (same spp and variant; the Dr.Jit
thread count does not change them, see ``docs/rendering.md``).
The directory layout is that of ``docs/rendering.md``.
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from calib.errors import RenderError, RigError
from calib.fileio import write_atomic

from .cache import RenderCache, code_version
from .mitsuba_env import mitsuba, thread_count, versions
from .outdir import make_output_dir
from .pngfile import png_bytes, write_png
from .rod_table import as_built_columns, has_as_built_columns
from .scene import RigScene

#: Loaded scenes kept per process (least recently used dropped first): a sweep over
#: rig geometry loads a new scene per point, and each holds its kernels and buffers.
SCENE_CACHE_SIZE = 4
_scenes: OrderedDict = OrderedDict()
#: Sensor fields that do not change the radiance (only the noise model), left out of cache keys.
#: Target keys that say only where the rods stand (each image's positions are keyed apart).
_LAYOUT_ONLY = ("placement", "translations")
_NOISE_ONLY = ("rows", "bit_depth", "exposure", "gain_dn_per_e", "full_well_e", "read_noise_e",
               "dark_offset_dn", "spp", "seed")


def derive_seed(seed: int, *parts) -> int:
    """A 32-bit seed from ``seed`` and labels (camera id, image index, purpose)."""
    text = ":".join(str(p) for p in (int(seed), *parts))
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


def get_scene(rig, *, max_rods=None, rod_shape="mesh", integrator="direct", variant=None,
              plate="auto") -> RigScene:
    """A :class:`RigScene` for these settings, built once and reused while it is among the
    :data:`SCENE_CACHE_SIZE` most recently used."""
    mi = mitsuba(variant)
    n = int(max_rods if max_rods is not None else rig.target.rods)
    # a scene is of what affects the radiance: rigs that differ in their target's layout or
    # their noise model share one (the rods are placed per image)
    parts = json.dumps(radiance_key_parts(rig), sort_keys=True, default=repr)
    key = (parts, n, rod_shape, integrator, mi.variant(), str(plate))
    if key in _scenes:
        _scenes.move_to_end(key)
    else:
        _scenes[key] = RigScene(rig, max_rods=n, rod_shape=rod_shape, integrator=integrator,
                                variant=mi.variant(), plate=plate)
        while len(_scenes) > SCENE_CACHE_SIZE:
            _scenes.popitem(last=False)
    return _scenes[key]


def cached_scene_count() -> int:
    """How many loaded scenes :func:`get_scene` keeps now (at most :data:`SCENE_CACHE_SIZE`)."""
    return len(_scenes)


def radiance_key_parts(rig) -> dict:
    """The parts of the resolved rig that affect the radiance (not the noise model, nor the
    ``[tolerances]``: a render is of the rig as built, :mod:`sim.as_built`; nor the target's
    ``placement`` and ``translations``: where the rods of an image stand is its own key part,
    so the same rods render once whatever layout the rig's target has)."""
    d = rig.to_dict()
    d.pop("tolerances", None)
    d["target"] = {k: v for k, v in d["target"].items() if k not in _LAYOUT_ONLY}
    d["sensor"] = {k: v for k, v in d["sensor"].items() if k not in _NOISE_ONLY}
    d.pop("optics", None)         # speckle acts after rendering (noisy_image), not on radiance
    return d


def _rod_sets(positions) -> list[tuple[int, np.ndarray, pd.DataFrame | None]]:
    """``[(image_index, xy (K, 2), table or None), ...]`` from a positions DataFrame or a
    list of arrays; ``table`` is the image's rows when they carry as-built columns."""
    if isinstance(positions, pd.DataFrame):
        for col in ("X_w", "Y_w"):
            if col not in positions:
                raise RenderError(f"positions need a {col!r} column")
        extra = has_as_built_columns(positions)
        groups = ([(0, positions)] if "translation" not in positions
                  else positions.groupby("translation", sort=True))
        return [(int(t), g[["X_w", "Y_w"]].to_numpy(dtype=float),
                 g.reset_index(drop=True) if extra else None) for t, g in groups]
    out = []
    for i, xy in enumerate(positions):
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        out.append((i, xy, None))
    return out


def render_lines(rig, positions, camera_id: int, spp: int | None = None, seed: int | None = None,
                 *, cache: RenderCache | None = None, variant: str | None = None,
                 rod_shape: str = "mesh", integrator: str = "direct", max_rods=None,
                 plate="auto", progress=None) -> np.ndarray:
    """Radiance lines of camera ``camera_id`` for a sequence of rod placements.

    Parameters
    ----------
    rig : calib.rig.Rig
    positions : DataFrame(translation, rod, X_w, Y_w) or sequence of arrays (K_i, 2)
        Positions of the rods of each image, mm. Images are taken in order of
        ``translation`` (or of the sequence); that index also labels the seed. A
        DataFrame may carry the as-built columns (:data:`sim.as_built.OPTIONAL_COLUMNS`:
        each rod's diameter, own tilt, foot height; :mod:`sim.rod_table`); without them
        the rods are the rig's nominal ones, bit for bit.
    camera_id : int
        1 or 2.
    spp, seed : int, optional
        Samples per pixel and base seed (default ``rig.sensor.spp`` / ``.seed``).
    cache : RenderCache, optional
        Default: ``RenderCache()`` (``$LINESCAN_CACHE`` or ``~/.cache/linescan``).
    variant, rod_shape, integrator, max_rods, plate :
        See :class:`sim.scene.RigScene`.
    progress : tqdm, optional
        Advanced by one per image.

    Returns
    -------
    ndarray, shape (n_images, width_px)
        Radiance per pixel (Mitsuba units, see ``docs/rendering.md``).
    """
    return render_cameras(rig, positions, (camera_id,), spp, seed, cache=cache,
                          variant=variant, rod_shape=rod_shape, integrator=integrator,
                          max_rods=max_rods, plate=plate, progress=progress)[camera_id]


def render_cameras(rig, positions, camera_ids=(1, 2), spp: int | None = None,
                   seed: int | None = None, *, cache: RenderCache | None = None,
                   variant: str | None = None, rod_shape: str = "mesh",
                   integrator: str = "direct", max_rods=None, plate="auto",
                   progress=None) -> dict[int, np.ndarray]:
    """:func:`render_lines` for several cameras: ``{camera_id: (n_images, width_px)}``.

    Placements are the outer loop, so each is set up once for all cameras (moving
    rods rebuilds Mitsuba's top-level acceleration structure, a few ms).
    """
    spp = int(rig.sensor.spp if spp is None else spp)
    seed = int(rig.sensor.seed if seed is None else seed)
    for cid in camera_ids:
        if cid not in (1, 2):
            raise RenderError(f"camera id must be 1 or 2, got {cid!r}")
    if spp < 1:
        raise RenderError(f"spp must be >= 1, got {spp}")
    sets = _rod_sets(positions)
    n_rods = max([len(xy) for _, xy, _ in sets] + [int(max_rods or rig.target.rods)])
    cache = RenderCache() if cache is None else cache
    mi = mitsuba(variant)
    # no thread count in the key: renders are bitwise the same for any count (test_render.py)
    base = {"rig": radiance_key_parts(rig), "spp": spp, "variant": mi.variant(),
            "rod_shape": rod_shape, "integrator": integrator,
            "max_rods": n_rods, "plate": str(plate)}
    lines: dict[int, list] = {cid: [] for cid in camera_ids}
    for index, xy, table in sets:
        placed = []
        # as-built columns join the key only when present: nominal keys stay as they were
        built = {} if table is None else {"rods_as_built": as_built_columns(table)}
        for cid in camera_ids:
            s = derive_seed(seed, cid, index, "render")
            key = cache.key(**base, camera=cid, rods=xy, seed=s, **built)

            def compute(xy=xy, s=s, cid=cid, placed=placed, table=table):
                sc = get_scene(rig, max_rods=n_rods, rod_shape=rod_shape,
                               integrator=integrator, variant=variant, plate=plate)
                if not placed:
                    if table is None:
                        sc.place_rods(xy[:, 0], xy[:, 1])
                    else:
                        sc.place_table(table)
                    placed.append(True)
                return sc.render_line(cid, spp, s)

            lines[cid].append(cache.get_or_compute(key, compute, camera=cid, image=index))
            if progress is not None:
                progress.update(1)
    width = {c.id: c.width_px for c in rig.cameras}
    return {cid: np.stack(v) if v else np.zeros((0, width[cid])) for cid, v in lines.items()}


def noisy_image(rig, radiance_line, seed: int, camera_id: int, index) -> np.ndarray:
    """uint16 image (rows, W) of one radiance line: laser speckle when ``rig.optics.speckle``
    (:func:`sim.speckle.speckled`, seeded by ``(seed, camera, index, "speckle")``), then
    :func:`sim.noise.apply_sensor`."""
    from .noise import apply_sensor
    from .speckle import speckled
    line = speckled(rig, np.asarray(radiance_line, dtype=float), camera_id,
                    derive_seed(seed, camera_id, index, "speckle"))
    rng = np.random.default_rng(derive_seed(seed, camera_id, index, "noise"))
    return apply_sensor(line, rig.sensor, rng)


class _NoBar:
    # what a quiet run advances instead of a tqdm bar (and imports no tqdm for)
    def update(self, n=1):
        pass

    close = update


def _progress(total: int, enabled: bool, desc: str):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="line", disable=not enabled, leave=False)


def _manifest(rig, *, spp, seed, cache, integrator, rod_shape, extra) -> dict:
    mi = mitsuba()
    return {"generator": "linescan render", "rig": rig.to_dict(),
            "rig_hash": rig.content_hash(), "spp": spp, "seed": seed, "variant": mi.variant(),
            "threads": thread_count(), "integrator": integrator, "rod_shape": rod_shape,
            "code_version": code_version(), "versions": versions(),
            "cache": {"dir": str(cache.root), "enabled": cache.enabled},
            "max_dn": rig.sensor.max_dn, **extra}


def _resolve_translations(rig, n_translations):
    if n_translations is None:
        return rig
    n = int(n_translations)
    if n < 1:
        raise RigError(f"translations must be >= 1, got {n_translations}")
    if rig.target.placement == "zigzag":
        return rig.with_overrides({"target": {"translations": n}})
    if n > len(rig.target.placement):
        raise RigError(f"translations = {n} but the rig's explicit placement lists only "
                       f"{len(rig.target.placement)}")
    return rig.with_overrides({"target": {"placement": [list(p) for p in
                                                        rig.target.placement[:n]]}})


def render_dataset(rig, out_dir, n_translations: int | None = None, spp: int | None = None,
                   seed: int | None = None, progress: bool = True, *, variant=None,
                   cache: RenderCache | None = None, integrator="direct") -> Path:
    """Render a calibration data set into ``out_dir`` (layout: ``docs/rendering.md``).

    Writes ``camK_tNN.png`` (16-bit, rows × width), ``targets.csv`` (the map coordinates),
    ``truth.csv`` (:func:`sim.truth.ground_truth` of the rig as built), ``rig.json`` (the
    design cameras the detector orders and gates with,
    :func:`calib.modelfile.cameras_to_json`) and ``manifest.json`` (``rig``: the nominal
    rig with its ``[tolerances]``; ``known_rig``: the rig as its user knows it,
    :attr:`sim.as_built.AsBuilt.known`, what ``--rig RENDER_DIR`` reads; ``as_built``: the
    draw's seed, the rig as built and the as-built positions table,
    :meth:`sim.as_built.AsBuilt.manifest`).
    The rig as built is drawn by :func:`sim.as_built.draw` from
    :func:`sim.as_built.as_built_seed` of ``seed``; without tolerances it is ``rig``.

    Parameters
    ----------
    rig : calib.rig.Rig
    out_dir : str or Path
    n_translations : int, optional
        Number of target placements (default ``rig.target.translations``, the rig
        file's name for the same count; CLI ``--translations``).
    spp, seed : int, optional
        Default ``rig.sensor.spp`` / ``rig.sensor.seed``.
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    Path of ``out_dir``.
    """
    from calib.modelfile import cameras_to_json

    from .as_built import as_built_seed, draw
    from .truth import ground_truth
    rig = _resolve_translations(rig, n_translations)
    spp = int(rig.sensor.spp if spp is None else spp)
    seed = int(rig.sensor.seed if seed is None else seed)
    cache = RenderCache() if cache is None else cache
    ab = draw(rig, as_built_seed(seed))
    out = make_output_dir(out_dir)
    pos = rig.target.positions()
    built = ab.place(pos, "wang2022")
    n_img = pos["translation"].nunique()
    bar = _progress(2 * n_img, progress, "render")
    try:
        lines = render_cameras(ab.rig, built, (1, 2), spp, seed, cache=cache,
                               variant=variant, integrator=integrator, progress=bar)
    finally:
        bar.close()
    frames = [(cid, int(t), line) for cid, cam_lines in lines.items()
              for t, line in zip(sorted(pos["translation"].unique()), cam_lines)]
    # drawn and encoded in threads (numpy and cv2 release the GIL) while this one writes the rest
    with ThreadPoolExecutor(thread_count()) as pool:
        pngs = pool.map(lambda f: png_bytes(noisy_image(rig, f[2], seed, f[0], f[1])), frames)
        write_atomic(out / "targets.csv", pos.to_csv(index=False))     # the map: as known
        truth = ground_truth(ab.rig, built)                              # as built
        write_atomic(out / "truth.csv", truth[["camera", "translation", "rod", "X_w", "Y_w",
                                               "u_true", "visible"]].to_csv(index=False,
                                                                          float_format="%.17g"))
        cameras_to_json(ab.known.cameras, out / "rig.json")             # design: as known
        man = _manifest(rig, spp=spp, seed=seed, cache=cache, integrator=integrator,
                        rod_shape="mesh", extra={"translations": int(n_img),
                                                 "cache_hits": cache.hits,
                                                 "cache_misses": cache.misses,
                                                 "known_rig": ab.known.to_dict(),
                                                 "as_built": {**ab.manifest(),
                                                              "positions": built.to_dict("list")}})
        write_atomic(out / "manifest.json", json.dumps(man, indent=1, sort_keys=True))
        for (cid, t, _), png in zip(frames, pngs):      # the frames, written here in order
            write_atomic(out / f"cam{cid}_t{t:02d}.png", png)
    return out


def render_points(rig, points_mm, spp: int | None = None, seed: int | None = None,
                  out_dir=None, *, cache: RenderCache | None = None, variant=None,
                  integrator="direct", progress: bool = False) -> dict[int, np.ndarray]:
    """Render a single rod standing at each of the points, seen by both cameras.

    Parameters
    ----------
    rig : calib.rig.Rig
    points_mm : array-like, shape (N, 2), or DataFrame
        Map positions ``(X_w, Y_w)`` of the rod, mm (e.g. Table 2's test points); or a
        table with ``X_w, Y_w`` and optionally the as-built columns
        (:mod:`sim.rod_table`), one row per point.
    spp, seed : int, optional
        Default ``rig.sensor.spp`` / ``rig.sensor.seed``.
    out_dir : str or Path, optional
        If given, also write ``camK_pNN.png`` (noisy 16-bit images), ``points.csv``
        (``point, X_w, Y_w``), ``truth.csv`` (``camera, point, X_w, Y_w, u_true,
        visible``) and ``manifest.json``.

    Returns
    -------
    dict
        ``{camera_id: radiance (N, width_px)}`` for cameras 1 and 2.
    """
    table = points_mm.reset_index(drop=True) if isinstance(points_mm, pd.DataFrame) else None
    P = np.asarray(points_mm, dtype=float) if table is None else \
        table[["X_w", "Y_w"]].to_numpy(dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or not np.all(np.isfinite(P)):
        raise RenderError(f"points must be a finite (N, 2) array in mm, got shape {P.shape}")
    spp = int(rig.sensor.spp if spp is None else spp)
    seed = int(rig.sensor.seed if seed is None else seed)
    cache = RenderCache() if cache is None else cache
    bar = _progress(2 * len(P), progress, "render points")
    try:
        sets = [p[None] for p in P] if table is None else \
            table.drop(columns=["translation"], errors="ignore").assign(
                translation=np.arange(len(P)))
        out = render_cameras(rig, sets, (1, 2), spp, seed, cache=cache,
                             variant=variant, integrator=integrator, max_rods=1, progress=bar)
    finally:
        bar.close()
    if out_dir is not None:
        from .truth import ground_truth
        d = make_output_dir(out_dir)
        for cid, lines in out.items():
            for i, line in enumerate(lines):
                write_png(d / f"cam{cid}_p{i:02d}.png", noisy_image(rig, line, seed, cid, i))
        pts = pd.DataFrame({"point": np.arange(len(P)), "X_w": P[:, 0], "Y_w": P[:, 1]})
        write_atomic(d / "points.csv", pts.to_csv(index=False))
        rods = pd.DataFrame({"translation": np.arange(len(P)), "rod": 0,
                             "X_w": P[:, 0], "Y_w": P[:, 1]})
        if table is not None:
            rods = rods.assign(**as_built_columns(table))
        truth = ground_truth(rig, rods)
        truth = truth.rename(columns={"translation": "point"})
        write_atomic(d / "truth.csv", truth[["camera", "point", "X_w", "Y_w", "u_true",
                                             "visible"]].to_csv(index=False, float_format="%.17g"))
        man = _manifest(rig, spp=spp, seed=seed, cache=cache, integrator=integrator,
                        rod_shape="mesh", extra={"points": P.tolist()})
        write_atomic(d / "manifest.json", json.dumps(man, indent=1, sort_keys=True))
    return out
