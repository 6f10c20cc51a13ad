"""Mitsuba set-up, the line-scan sensor plugin, determinism, the render cache and the CLI.

Physics of the rendered profiles (biases, distortion, self-shadowing, statistics) is in
``test_render_physics.py``. Rendering tests use a few samples per pixel.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from calib import distortion
from calib.errors import RenderError
from calib.model import TABLE1
from calib.rig import load_rig
from sim import geometry
from sim.cache import CacheWarning, RenderCache
from sim.mitsuba_env import LLVM_LIBRARY

pytestmark = pytest.mark.render

PY = sys.executable


@pytest.fixture(scope="module")
def mi(render_variant):
    from sim.mitsuba_env import mitsuba
    return mitsuba(render_variant)


@pytest.fixture(scope="module")
def rig():
    return load_rig()


def _run(code: str, env_extra: dict) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    env.update(env_extra)
    return subprocess.run([PY, "-c", code], capture_output=True, text=True, env=env,
                          timeout=120, cwd=os.path.dirname(os.path.dirname(__file__)))


# -- environment ---------------------------------------------------------------------------
def test_importing_sim_does_not_import_mitsuba():
    r = _run("import sys, sim.render, sim.scene, sim.cli, sim.cache, sim.sensor\n"
             "print('mitsuba' in sys.modules, 'drjit' in sys.modules)", {})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "False"]


@pytest.mark.skipif(not os.path.exists(LLVM_LIBRARY), reason="libllvm19 not installed")
def test_llvm19_is_chosen_when_unset():
    r = _run("from sim.mitsuba_env import *\nimport os\nmi = mitsuba()\n"
             "print(os.environ['DRJIT_LIBLLVM_PATH'], mi.variant(), llvm_version()[0])", {})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [LLVM_LIBRARY, "llvm_ad_rgb", "19"]


@pytest.mark.parametrize("lib", ["/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1", "/nonexistent.so"])
def test_bad_llvm_falls_back_with_a_hint(lib):
    if lib != "/nonexistent.so" and not os.path.exists(lib):
        pytest.skip(f"{lib} not installed")
    code = ("import warnings\nfrom sim.mitsuba_env import *\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    mi = mitsuba()\n"
            "print(mi.variant()); print(w[0].message)\n"
            "try:\n    choose_variant('llvm_ad_rgb')\n"
            "except RenderError as e:\n    print('RAISED', e)\n")
    r = _run(code, {"DRJIT_LIBLLVM_PATH": lib})
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "scalar_rgb"
    assert "falling back" in lines[1] and "apt-get install -y libllvm19" in lines[1]
    assert lines[2].startswith("RAISED") and "DRJIT_LIBLLVM_PATH" in lines[2]


def test_unknown_variant_is_a_render_error():
    from sim.mitsuba_env import choose_variant
    with pytest.raises(RenderError, match="unknown Mitsuba variant 'nope'"):
        choose_variant("nope")


# -- the sensor ----------------------------------------------------------------------------
@pytest.mark.parametrize("k", [TABLE1[0].k, TABLE1[1].k, (0.05, -0.3, 0.3), (0.0, 0.0, 0.0),
                               (0.05, 0.0, 0.0), (0.0, 0.0, 0.3)])
def test_sensor_newton_matches_calib_undistort(mi, k):
    from sim.sensor import undistort_dr
    lo, hi = TABLE1[0].xd_range()                    # the sensor's distorted range
    xd = np.linspace(lo, hi, 3001)
    got = np.array(undistort_dr(mi.Float(xd), *k), dtype=float)
    ref = distortion.undistort(xd, k)
    assert np.all(np.isfinite(ref))
    # float32 arithmetic: |x| < 1 so a few ulps of 6e-8; 1e-6 is 0.0014 px at alpha = 1428
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6)


def _edge_lens(k0, k1):
    """The most negative k2 that calib.lens still inverts over camera 1's whole sensor."""
    from calib import lens
    a, b = -3.0, 0.0
    for _ in range(50):
        m = 0.5 * (a + b)
        try:
            lens.check_invertible(lens.eq7_coeffs((k0, k1, m)), *TABLE1[0].xd_range())
            b = m
        except Exception:
            a = m
    return (k0, k1, b)


def _pinned_lenses():
    """Table 1, random draws that calib.lens accepts over the sensor, and edge lenses."""
    from calib import lens
    from calib.errors import DistortionNotInvertibleError
    rng, out = np.random.default_rng(11), [TABLE1[0].k, TABLE1[1].k]
    while len(out) < 14:
        k = (rng.uniform(-0.05, 0.05), rng.uniform(-0.5, 0.5), rng.uniform(-1.5, 1.5))
        try:
            lens.check_invertible(lens.eq7_coeffs(k), *TABLE1[0].xd_range())
            out.append(k)
        except DistortionNotInvertibleError:
            pass
    return out + [_edge_lens(0.0, 0.0), _edge_lens(0.02, -0.1)]


#: Pin of the sensor's Dr.Jit inversion to calib.lens: |Δx̃| p'(x̃) (the miss in x̃'), float32.
SENSOR_PIN_XD = 1e-6


@pytest.mark.parametrize("k", _pinned_lenses())
def test_sensor_inversion_is_pinned_to_calib_lens_over_the_whole_sensor(mi, k):
    """sim.sensor.undistort_dr (Dr.Jit) against calib.lens.undistort (the one inversion) at
    every pixel edge and centre, up to lenses at the edge of the invertible interval
    (slope MIN_SLOPE there): float32 rounding divided by the slope."""
    from calib import lens
    from sim.sensor import undistort_dr
    cam, c = TABLE1[0], lens.eq7_coeffs(k)
    u = np.arange(-0.5, cam.width_px, 0.5)
    ref = lens.undistort(cam, u, c)
    assert np.all(np.isfinite(ref))
    got = np.array(undistort_dr(mi.Float((u - cam.u0_px) / cam.alpha_px), *k), dtype=float)
    assert np.all(np.abs(got - ref) * lens.derivative(c, ref) <= SENSOR_PIN_XD)


def test_sensor_refuses_exactly_the_lenses_calib_lens_cannot_invert(mi):
    from sim.sensor import sensor_dict
    k0, k1, k2 = _edge_lens(0.0, 0.0)
    R, t = geometry.camera_pose_3d(TABLE1[0])
    mi.load_dict(sensor_dict(TABLE1[0].replace(k0=k0, k1=k1, k2=k2), R, t))      # accepted
    beyond = TABLE1[0].replace(k0=k0, k1=k1, k2=k2 * (1 + 1e-9))
    with pytest.raises(RuntimeError, match="not invertible"):
        mi.load_dict(sensor_dict(beyond, R, t))


def test_k1_alone_at_minus_0_3_is_not_invertible_over_the_sensor():
    """Why the distortion tests use k1 = -0.3 only together with k2 = 0.3: alone, Eq. 7
    folds over at |x| = 1.054, whose image 0.703 is inside the sensor's range 0.72."""
    from calib.errors import DistortionNotInvertibleError
    with pytest.raises(DistortionNotInvertibleError):
        distortion.check_invertible((0.0, -0.3, 0.0), *TABLE1[0].xd_range())


def _scene(rig, **kw):
    from sim.render import get_scene
    return get_scene(rig, **kw)


@pytest.mark.parametrize("tilts", [(0.0, 0.0), (0.4, -0.3)])
def test_sensor_rays_project_back_to_their_pixel(mi, rig, tilts):
    """A ray emitted for film position u' hits points whose 3-D projection is u'."""
    r = rig.with_overrides({"misalignment": {"camera_tilt_pixel_axis_deg": [tilts[0], 0.0],
                                             "camera_tilt_optical_axis_deg": [tilts[1], 0.0]},
                            "sensor": {"psf_sigma_px": 0.0}})
    sc = _scene(r)
    sensor = sc.sensor(1)
    cam = r.camera(1)
    u = np.linspace(-0.5, cam.width_px - 0.5, 501, endpoint=False)
    py = np.linspace(0.0, 0.999, 501)
    pos = mi.Point2f((u + 0.5) / cam.width_px, py)
    ray, w = sensor.sample_ray(0.0, 0.0, pos, mi.Point2f(0.3, 0.7))
    o = np.array(ray.o, dtype=float).T
    d = np.array(ray.d, dtype=float).T
    R, t = geometry.camera_pose_3d(cam, *tilts)
    for dist in (800.0, 2500.0):
        P = o + dist * d
        np.testing.assert_allclose(geometry.project_3d(cam, R, t, P), u, atol=2e-3)
        Pc = P @ R.T + t
        # the pixel's physical height: y_c / z_c uniform over one pixel, centred
        np.testing.assert_allclose(Pc[:, 1] / Pc[:, 2] * cam.alpha_px, py - 0.5, atol=1e-4)
    np.testing.assert_allclose(o, np.broadcast_to(-R.T @ t, o.shape), atol=1e-3)
    assert np.all(np.array(w, dtype=float) == 1.0)


def test_sensor_psf_perturbs_film_position(mi, rig):
    """The aperture sample drives a Gaussian offset of std psf_sigma_px along the line."""
    sc = _scene(rig)
    sensor, cam = sc.sensor(1), rig.camera(1)
    rng = np.random.default_rng(3)
    n = 200_000
    a = rng.random((2, n))
    u0 = 700.0
    ray, _ = sensor.sample_ray(0.0, 0.0, mi.Point2f(np.full(n, (u0 + 0.5) / cam.width_px),
                                                   np.full(n, 0.5)), mi.Point2f(a[0], a[1]))
    P = np.array(ray.o, dtype=float).T + 1500.0 * np.array(ray.d, dtype=float).T
    u = geometry.project_3d(cam, *geometry.camera_pose_3d(cam), P)
    sigma = rig.sensor.psf_sigma_px
    # sample mean and std of n normal draws: se(mean) = s/sqrt(n), se(std) ~ s/sqrt(2n)
    assert abs(u.mean() - u0) < 5 * sigma / np.sqrt(n)
    assert abs(u.std() - sigma) < 5 * sigma / np.sqrt(2 * n)


def test_sensor_rejects_bad_film(mi):
    from sim.sensor import sensor_dict
    R, t = geometry.camera_pose_3d(TABLE1[0])
    d = sensor_dict(TABLE1[0], R, t)
    d["film"]["height"] = 3
    with pytest.raises(RuntimeError, match="film of height 1"):
        mi.load_dict(d)


def test_scene_cache_is_bounded(mi, rig, monkeypatch):
    from sim import render
    monkeypatch.setattr(render, "SCENE_CACHE_SIZE", 2)
    rigs = [rig.with_overrides({"target.rod_reflectance": v}) for v in (0.51, 0.52, 0.53)]
    scenes = [render.get_scene(r) for r in rigs]
    assert render.cached_scene_count() == 2
    assert render.get_scene(rigs[2]) is scenes[2]          # the most recent ones are kept
    assert render.get_scene(rigs[0]) is not scenes[0]      # the oldest was dropped


# -- determinism and recompilation ---------------------------------------------------------
def test_same_seed_same_bits_other_seed_other_bits(rig, tmp_path):
    from sim.render import render_lines
    pos = rig.target.positions().query("translation < 2")
    off = RenderCache(enabled=False)
    a = render_lines(rig, pos, 1, spp=8, seed=5, cache=off)
    b = render_lines(rig, pos, 1, spp=8, seed=5, cache=off)
    c = render_lines(rig, pos, 1, spp=8, seed=6, cache=off)
    assert a.shape == (2, 2048)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    # each image depends only on (seed, camera, translation): rendering it alone gives the same
    alone = render_lines(rig, pos.query("translation == 1"), 1, spp=8, seed=5, cache=off)
    assert np.array_equal(alone[0], a[1])


def test_moving_rods_and_changing_camera_recompile_nothing(mi, rig):
    import drjit as dr
    sc = _scene(rig)
    pos = rig.target.positions()
    p0 = pos.query("translation == 0")
    sc.place_rods(p0.X_w, p0.Y_w)
    sc.render_line(1, 4, 0)
    sc.render_line(2, 4, 0)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()                       # clears it
        p1 = pos.query("translation == 3")
        sc.place_rods(p1.X_w, p1.Y_w)
        sc.render_line(1, 4, 1)
        cam = rig.camera(2)
        sc.sensor(2).set_camera(cam.alpha_px + 5, cam.u0_px - 3, (0.01, -0.02, 0.0),
                                *geometry.camera_pose_3d(cam, 0.2, 0.0), 0.5)
        sc.render_line(2, 4, 1)
        jit = [k for k in dr.kernel_history() if str(k["type"]).endswith("JIT")]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        sc.sensor(2).set_camera(cam.alpha_px, cam.u0_px, cam.k, *geometry.camera_pose_3d(cam),
                                rig.sensor.psf_sigma_px)
    assert jit, "no kernel launched"
    assert all(k.get("cache_hit") for k in jit), "a kernel was compiled anew"


# -- cache -----------------------------------------------------------------------------------
def test_cache_round_trip_and_key_sensitivity(tmp_path):
    c = RenderCache(tmp_path)
    k = c.key(a=1, b=[1.0, 2.0], arr=np.arange(3.0))
    assert k == c.key(b=[1.0, 2.0], a=1, arr=np.arange(3.0))
    assert k != c.key(a=1, b=[1.0, 2.0 + 1e-12], arr=np.arange(3.0))
    assert k != c.key(a=1, b=[1.0, 2.0], arr=np.arange(3.0) + 1e-9)
    x = np.random.default_rng(0).random(2048)
    assert c.get(k) is None
    c.put(k, x)
    assert np.array_equal(c.get(k), x)


@pytest.mark.parametrize("damage", ["flip", "truncate", "no_meta", "garbage_meta"])
def test_corrupt_cache_entry_is_detected_and_recomputed(tmp_path, damage):
    c = RenderCache(tmp_path)
    k = c.key(which=damage)
    x = np.linspace(0, 1, 2048)
    c.put(k, x)
    npy, meta = c._paths(k)
    if damage == "flip":
        b = bytearray(npy.read_bytes())
        b[-5] ^= 0x40
        npy.write_bytes(bytes(b))
    elif damage == "truncate":
        npy.write_bytes(npy.read_bytes()[:100])
    elif damage == "no_meta":
        meta.unlink()
    else:
        meta.write_text("{not json")
    calls = []
    with pytest.warns(CacheWarning, match="rendering it again"):
        y = c.get_or_compute(k, lambda: calls.append(1) or x * 2)
    assert calls == [1] and np.array_equal(y, x * 2)
    assert np.array_equal(c.get(k), x * 2)          # the fresh value replaced the bad one


def test_render_lines_uses_the_cache(rig, tmp_path):
    from sim.render import render_lines
    pos = rig.target.positions().query("translation == 2")
    c = RenderCache(tmp_path)
    a = render_lines(rig, pos, 2, spp=4, seed=1, cache=c)
    assert (c.hits, c.misses) == (0, 1)
    b = render_lines(rig, pos, 2, spp=4, seed=1, cache=c)
    assert (c.hits, c.misses) == (1, 1) and np.array_equal(a, b)
    # noise-model settings do not change the radiance, so they share the entry
    render_lines(rig.with_overrides({"sensor.read_noise_e": 50.0}), pos, 2, spp=4, seed=1, cache=c)
    assert c.hits == 2
    # the PSF does
    render_lines(rig.with_overrides({"sensor.psf_sigma_px": 0.5}), pos, 2, spp=4, seed=1, cache=c)
    assert c.misses == 2


# -- data set, points and CLI ---------------------------------------------------------------
def test_cli_render_writes_the_directory_layout(mi, rig, tmp_path, monkeypatch):
    import cv2

    from calib.modelfile import load_cameras
    from experiments.cli_main import main
    monkeypatch.setenv("LINESCAN_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "ds"
    assert main(["render", "--translations", "2", "--spp", "4", "--seed", "9", "--quiet",
                 "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["cam1_t00.png", "cam1_t01.png", "cam2_t00.png", "cam2_t01.png",
                     "manifest.json", "rig.json", "targets.csv", "truth.csv"]
    img = cv2.imread(str(out / "cam1_t00.png"), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.shape == (rig.sensor.rows, 2048)
    assert img.max() <= rig.sensor.max_dn
    truth = pd.read_csv(out / "truth.csv")
    assert list(truth.columns) == ["camera", "translation", "rod", "X_w", "Y_w", "u_true",
                                   "visible"]
    assert len(truth) == 2 * 2 * rig.target.rods
    targets = pd.read_csv(out / "targets.csv")
    assert list(targets.columns) == ["translation", "rod", "X_w", "Y_w"]
    assert load_cameras(out / "rig.json") == rig.cameras
    man = json.loads((out / "manifest.json").read_text())
    assert man["spp"] == 4 and man["seed"] == 9 and man["variant"] == mi.variant()
    assert man["rig"]["target"]["translations"] == 2
    for k in ("mitsuba", "drjit", "numpy"):
        assert man["versions"][k]
    assert man["threads"] >= 1


def test_cli_render_bad_input_is_one_line_exit_2(tmp_path, capsys):
    from experiments.cli_main import main
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensor]\nspp = -3\n")
    assert main(["render", "--rig", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("linescan render: error:") and "sensor.spp" in err
    assert len(err.splitlines()) == 1
    assert main(["render", "--variant", "nope", "--out", str(tmp_path / "o")]) == 2
    assert "unknown Mitsuba variant" in capsys.readouterr().err


def test_render_points_single_rod(rig, tmp_path):
    from calib.synthetic import TABLE2_POINTS
    from sim.render import render_points
    pts = np.asarray(TABLE2_POINTS)[:2]
    out = render_points(rig, pts, spp=16, seed=2, out_dir=tmp_path,
                        cache=RenderCache(enabled=False))
    from calib.model import camera_coords
    truth = pd.read_csv(tmp_path / "truth.csv")
    for cid in (1, 2):
        cam = rig.camera(cid)
        assert out[cid].shape == (2, 2048)
        for i in range(2):
            u = truth.query(f"camera == {cid} and point == {i}").u_true.item()
            lit = np.flatnonzero(out[cid][i] > 0)
            # one rod around its axis's projection: half its angular width, PSF tails, a pixel
            Z_c = camera_coords(cam, *pts[i])[1]
            half = cam.alpha_px * rig.target.rod_diameter_mm / 2 / Z_c * 1.3 \
                + 5 * rig.sensor.psf_sigma_px + 1
            assert lit.size > 3 and lit.min() > u - half and lit.max() < u + half
    assert (tmp_path / "cam2_p01.png").exists()
