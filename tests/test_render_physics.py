"""What the rendered profiles say: detection bias, distortion, self-shadowing, misalignment,
and a statistical comparison with an analytic expectation.

Measured figures are printed (``pytest -s``) and quoted in ``docs/rendering.md``. A failed
statistical comparison writes its profiles as PNG files into the test's ``tmp_path``.
"""

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from calib.detect import detect_line
from calib.model import project, ray_world
from calib.rig import load_rig
from calib.rod_matching import detect_image
from sim.cache import RenderCache
from sim.render import noisy_image, render_lines, render_points
from sim.truth import ground_truth

pytestmark = pytest.mark.render
OFF = RenderCache(enabled=False)
#: The figures of docs/rendering.md were measured on the default rig with the zigzag layout.
ZIGZAG_RIG = Path(__file__).resolve().parents[1] / "scenes" / "zigzag.toml"


def documented_rig(overrides=None):
    """The rig the documented figures were measured on (zigzag layout), with overrides."""
    return load_rig(ZIGZAG_RIG, overrides=overrides)

#: The figures docs/rendering.md ("Findings") quotes, measured by these tests with their
#: fixed seeds. Each test holds its figure to a band of a few times the Monte Carlo noise
#: of that figure (centroid of one rod at 1024 spp: ~0.03 px; rms over 112-224 rods moves
#: by well under 0.01 px between seeds), so the band catches a change of the renderer or
#: the detector, not only a gross failure.
DOCUMENTED = {
    "1mm_rms_px": (0.047, 0.02), "1mm_max_px": (0.12, 0.08),
    "10mm_mean_px": (-0.148, 0.03), "10mm_rms_px": (0.328, 0.03), "10mm_max_px": (1.046, 0.1),
    "cylinder_median_ratio": (0.48, 0.05),
    "distortion_max_px": (0.034, 0.016),     # upper limit 0.05 px: MC noise at 16384 spp
}


def _near_documented(name, value):
    doc, tol = DOCUMENTED[name]
    assert abs(value - doc) <= tol, f"{name} = {value:.4f}, documented {doc} ± {tol}"


def _detect_vs_truth(rig, spp, seed, n_translations, rod_shape="mesh"):
    """Detected centroid minus u_true for every visible rod, both cameras (DataFrame)."""
    pos = rig.target.positions().query(f"translation < {n_translations}")
    truth = ground_truth(rig, pos)
    rows = []
    for cid in (1, 2):
        lines = render_lines(rig, pos, cid, spp, seed, cache=OFF, rod_shape=rod_shape)
        for tr, line in enumerate(lines):
            peaks = detect_line(line * 1e4)          # noise-free radiance, scaled to DN-like
            for r in truth.query(f"camera == {cid} and translation == {tr} and visible"
                                 ).itertuples():
                j = int(np.argmin(np.abs(peaks.u_px.to_numpy() - r.u_true)))
                rows.append((cid, tr, r.rod, peaks.u_px.iloc[j] - r.u_true,
                             peaks.amplitude.iloc[j] / 1e4))
    return pd.DataFrame(rows, columns=["camera", "translation", "rod", "du_px", "amplitude"])


def _summary(df):
    du = df.du_px.to_numpy()
    return du.mean(), math.sqrt(np.mean(du ** 2)), np.abs(du).max()


# -- detection against truth -----------------------------------------------------------------
def test_detection_bias_1mm_rods_is_below_0_1_px():
    rig = documented_rig(overrides={"target.rod_diameter_mm": 1.0})
    df = _detect_vs_truth(rig, spp=1024, seed=4, n_translations=7)
    mean, rms, worst = _summary(df)
    print(f"\n1 mm rods, 1024 spp: bias mean {mean:+.4f} px, rms {rms:.4f} px, max {worst:.4f} px")
    assert len(df) == 2 * 7 * 8
    assert abs(mean) < 0.1 and rms < 0.1
    _near_documented("1mm_rms_px", rms)
    _near_documented("1mm_max_px", worst)


@pytest.fixture(scope="module")
def default_mesh_1024():
    """Detected minus true u on the default rig at 1024 spp (shared by two tests)."""
    return _detect_vs_truth(documented_rig(), spp=1024, seed=4, n_translations=7)


def test_detection_bias_10mm_rods_is_near_1_px_and_reported(default_mesh_1024):
    """The lit arcs of a 10 mm rod are off its axis: the centroid is biased by up to ~1 px."""
    df = default_mesh_1024
    mean, rms, worst = _summary(df)
    print(f"\n10 mm rods, 1024 spp: bias mean {mean:+.4f} px, rms {rms:.4f} px, "
          f"max {worst:.4f} px")
    # 1 mm rods at the same spp stay below 0.1 px rms: this is geometry, not noise
    _near_documented("10mm_mean_px", mean)
    _near_documented("10mm_rms_px", rms)
    _near_documented("10mm_max_px", worst)


# -- distortion ------------------------------------------------------------------------------
def _with_k(k):
    return documented_rig(overrides={"target.rod_diameter_mm": 1.0, "cameras": [
        {"id": 1, "k0": k[0], "k1": k[1], "k2": k[2]},
        {"id": 2, "k0": k[0], "k1": k[1], "k2": k[2]}]})


@pytest.fixture(scope="module")
def undistorted_detections():
    return _distortion_detections((0.0, 0.0, 0.0))


def _distortion_detections(k):
    rig = _with_k(k)
    # 16384 spp: the centroid's Monte Carlo noise is ~0.014 px rms on a 1 mm rod (measured;
    # 0.047 at 1024, 0.023 at 4096), well inside the 0.05 px tolerance
    df = _detect_vs_truth(rig, spp=16384, seed=8, n_translations=1)
    pos = rig.target.positions().query("translation < 1")
    df["u_model"] = [float(project(rig.camera(r.camera), pos.X_w.iloc[r.rod],
                                   pos.Y_w.iloc[r.rod])) for r in df.itertuples()]
    df["u_det"] = df.u_model + df.du_px
    return df


@pytest.mark.slow
@pytest.mark.parametrize("k", [(0.05, -0.3, 0.3),
                               pytest.param((0.05, 0.0, 0.0), marks=pytest.mark.slow),
                               pytest.param((0.0, 0.0, 0.3), marks=pytest.mark.slow)])
def test_distortion_shifts_detections_by_the_analytic_amount(undistorted_detections, k):
    a = undistorted_detections
    b = _distortion_detections(k)
    shift_model = b.u_model.to_numpy() - a.u_model.to_numpy()
    shift_det = b.u_det.to_numpy() - a.u_det.to_numpy()
    err = shift_det - shift_model
    print(f"\nk = {k}: analytic shifts up to {np.abs(shift_model).max():.2f} px; detected - "
          f"analytic: rms {np.sqrt(np.mean(err ** 2)):.4f}, max {np.abs(err).max():.4f} px")
    assert np.abs(shift_model).max() > 1.0            # the distortion is strong
    assert np.all(np.abs(err) < 0.05)
    if k == (0.05, -0.3, 0.3):
        _near_documented("distortion_max_px", np.abs(err).max())


# -- analytic cylinder vs mesh rods -------------------------------------------------------
@pytest.mark.slow
def test_analytic_cylinder_self_shadows_mesh_rods_do_not(default_mesh_1024):
    """Mitsuba's float32 ``cylinder`` puts hit points ~0.05 mm inside the rod at 1.45 m, so
    shadow rays hit the rod itself: it loses much of its lit intensity and its centroid
    moves. The mesh rod (256 facets) matches the analytic expectation."""
    mesh = default_mesh_1024
    cyl = _detect_vs_truth(documented_rig(), spp=1024, seed=4, n_translations=7,
                           rod_shape="cylinder")
    ratio = cyl.amplitude.to_numpy() / mesh.amplitude.to_numpy()
    dd = cyl.du_px.to_numpy() - mesh.du_px.to_numpy()
    print(f"\ncylinder / mesh peak amplitude: median {np.median(ratio):.3f}, min "
          f"{ratio.min():.3f}; centroid moved by up to {np.abs(dd).max():.3f} px "
          f"(rms {np.sqrt(np.mean(dd ** 2)):.3f})")
    assert np.median(ratio) < 0.75
    _near_documented("cylinder_median_ratio", float(np.median(ratio)))
    # the same profile comparison that the mesh rod passes: the cylinder fails it badly
    rig1 = documented_rig(overrides={"lasers": [{"id": 2, "power": 0.0}]})
    E = expected_profile(rig1, 1, 0.0, 0.0)
    for shape, expect_ok in (("mesh", True), ("cylinder", False)):
        R = np.stack([render_lines(rig1, [[(0.0, 0.0)]], 1, 64, s, cache=OFF, max_rods=1,
                                   rod_shape=shape)[0] for s in range(16)])
        se = R.std(0, ddof=1) / 4.0
        lit = se > 0
        t = (R.mean(0)[lit] - E[lit]) / se[lit]
        print(f"{shape}: lit intensity {R.mean(0).sum() / E.sum():.3f} of the expectation, "
              f"max |t| {np.abs(t).max():.1f}")
        assert (np.abs(t).max() < 6.0) == expect_ok


# -- misalignment -----------------------------------------------------------------------------
def test_laser_sheets_moved_out_of_the_viewing_plane_make_the_rods_vanish():
    # 3 mm is three sheet thicknesses and six half pixel-heights above Z_w = 0
    rig = documented_rig(overrides={"misalignment.laser_offset_mm": [3.0, 3.0]})
    pos = rig.target.positions().query("translation == 0")
    truth = ground_truth(rig, pos)
    assert not truth.visible.any() and set(truth.reason) == {"unlit"}
    for cid in (1, 2):
        line = render_lines(rig, pos, cid, 64, 1, cache=OFF)[0]
        assert np.all(line == 0.0)
        img = noisy_image(rig, line, 1, cid, 0)
        rods = detect_image(img, n_rods=8,
                            predicted_u_px=project(rig.camera(cid), pos.X_w, pos.Y_w))
        assert not rods.found.any()
    # the same rig with the sheets in place: every rod is found
    ok = documented_rig()
    img = noisy_image(ok, render_lines(ok, pos, 1, 64, 1, cache=OFF)[0], 1, 1, 0)
    rods = detect_image(img, n_rods=8, predicted_u_px=project(ok.camera(1), pos.X_w, pos.Y_w))
    assert rods.found.all()


# -- statistical comparison --------------------------------------------------------------------
def expected_profile(rig, camera_id, X_mm, Y_mm, n_sub=64, n_gh=24):
    """Expected radiance (W,) of a lone mesh-free (circular) rod in the viewing plane.

    Quadrature over each pixel (``n_sub`` positions) and the Gaussian PSF (``n_gh``
    Gauss–Hermite nodes) of: the ray of the distorted pixel coordinate
    (:func:`calib.model.ray_world`), its hit on the rod's circle, and the direct light
    of each laser as Mitsuba's projector and diffuse BSDF define it
    (``L = ρ/π · power · d²/(z² cos a) · cos i · coverage``; z the depth along the laser
    axis, a the angle off it, i the incidence angle, coverage the fraction of the
    pixel's height inside the sheet).
    """
    from sim import geometry
    from sim.scene import sheet_texels
    cam = rig.camera(camera_id)
    r = rig.target.rod_diameter_mm / 2.0
    rho = rig.target.rod_reflectance
    sigma = rig.sensor.psf_sigma_px
    g, w = np.polynomial.hermite_e.hermegauss(n_gh)
    w = w / w.sum()
    sub = (np.arange(n_sub) + 0.5) / n_sub - 0.5
    # only pixels within the rod's angular half width (plus PSF tails) can be lit
    from calib.model import camera_coords
    u_c = float(project(cam, X_mm, Y_mm))
    half = 1.5 * cam.alpha_px * r / camera_coords(cam, X_mm, Y_mm)[1] + 6 * sigma + 2
    pix = np.arange(max(0, int(u_c - half)), min(cam.width_px, int(u_c + half) + 1))
    u = pix[:, None, None] + sub[None, :, None] + sigma * g[None, None, :]
    C, d = ray_world(cam, u.ravel())
    P = np.array([X_mm, Y_mm])
    oc = C - P
    b = d @ oc
    disc = b ** 2 - (oc @ oc - r * r)
    hit = disc > 0
    t = -b - np.sqrt(np.where(hit, disc, 0.0))
    H = C + t[:, None] * d
    n = (H - P) / r
    Z_c = camera_coords(cam, H[:, 0], H[:, 1])[1]
    L = np.zeros(len(t))
    for las in rig.lasers:
        if las.power <= 0:
            continue
        sh = geometry.laser_sheet(las)
        _, pitch = sheet_texels(sh)
        v = np.c_[H, np.zeros(len(H))] - sh.origin
        dist = np.linalg.norm(v, axis=1)
        z = v @ sh.aim_dir
        cos_a = z / dist
        cos_i = np.maximum(0.0, -(np.c_[n, np.zeros(len(n))] * v).sum(1) / dist)
        E = las.power * sh.ref_distance_mm ** 2 / (z ** 2 * cos_a)
        coverage = np.minimum(1.0, pitch * z / (Z_c / cam.alpha_px))
        L += rho / math.pi * E * cos_i * coverage
    L = np.where(hit, L, 0.0).reshape(u.shape)
    out = np.zeros(cam.width_px)
    out[pix] = (L * w).sum(axis=2).mean(axis=1)
    return out


def _renders(rig, point, camera_id, seeds, spp):
    out = [render_points(rig, [point], spp=spp, seed=s, cache=OFF)[camera_id][0] for s in seeds]
    return np.stack(out)


def _write_failure_images(folder, name, rendered, expected, z):
    import cv2
    from matplotlib.figure import Figure
    folder.mkdir(parents=True, exist_ok=True)
    scale = 65535.0 / max(rendered.max(), expected.max(), 1e-12)
    cv2.imwrite(str(folder / f"{name}_renders.png"),
                np.clip(rendered * scale, 0, 65535).astype(np.uint16))
    cv2.imwrite(str(folder / f"{name}_expected.png"),
                np.clip(np.tile(expected, (8, 1)) * scale, 0, 65535).astype(np.uint16))
    lit = np.flatnonzero((expected > 0) | (rendered.mean(0) > 0))
    sl = slice(max(lit.min() - 5, 0), lit.max() + 6) if lit.size else slice(None)
    fig = Figure(figsize=(8, 6))
    ax = fig.subplots(2, 1, sharex=True)
    x = np.arange(len(expected))[sl]
    ax[0].plot(x, rendered.mean(0)[sl], ".-", label="rendered mean")
    ax[0].plot(x, expected[sl], "-", label="expected")
    ax[0].legend()
    ax[1].plot(x, z[sl], ".-")
    ax[1].set_ylabel("Z / t")
    ax[1].set_xlabel("u (px)")
    fig.savefig(folder / f"{name}_profile.png", dpi=100)
    return folder


@pytest.mark.slow   # ~1.8 s a camera: 16 renders
@pytest.mark.parametrize("camera_id", [1, 2])
def test_rendered_profile_matches_the_analytic_expectation(camera_id, tmp_path):
    """Per-pixel t-test of 16 renders against the quadrature expectation, Bonferroni."""
    rig = documented_rig(overrides={"lasers": [{"id": 2, "power": 0.0}]})    # one laser
    point = (0.0, 0.0)                                                  # at its aim point
    spp = 64
    R = _renders(rig, point, camera_id, seeds=range(16), spp=spp)
    E = expected_profile(rig, camera_id, *point)
    mean, se = R.mean(0), R.std(0, ddof=1) / math.sqrt(len(R))
    active = (E > 0) | (se > 0)
    assert active.sum() > 5
    # pixels the rod cannot reach are exactly black in every render
    assert np.all(R[:, ~active] == 0.0)
    z = np.where(se > 0, (mean - E) / np.where(se > 0, se, 1.0), 0.0)
    alpha = 1e-3 / active.sum()
    t_crit = stats.t.ppf(1 - alpha / 2, df=len(R) - 1)
    # A pixel that no sample hit has se = 0 and escapes the t-test. Zero hits in N samples
    # has probability exp(-N p), p ~ E / L_hit the hit rate (a lit sample carries about the
    # profile's peak radiance L_hit); demand N p < 7 (probability > 1e-3) there.
    n_samples = len(R) * spp
    flat = active & (se == 0)
    bad = (np.abs(z) > t_crit) | (flat & (n_samples * E / E.max() > 7.0))
    if bad.any():
        folder = _write_failure_images(tmp_path / "render_failures", f"cam{camera_id}", R, E, z)
        pytest.fail(f"pixels {np.flatnonzero(bad)} differ from the expectation "
                    f"(|t| > {t_crit:.2f}); images in {folder}")
    print(f"\ncamera {camera_id}: {active.sum()} px compared, max |t| {np.abs(z).max():.2f} "
          f"(critical {t_crit:.2f}); peak rendered {mean.max():.4f}, expected {E.max():.4f}")


def test_two_seeds_give_statistically_equal_profiles(tmp_path):
    rig = documented_rig()
    pos = rig.target.positions().query("translation == 3")
    A = np.stack([render_lines(rig, pos, 1, 32, s, cache=OFF)[0] for s in range(8)])
    B = np.stack([render_lines(rig, pos, 1, 32, 100 + s, cache=OFF)[0] for s in range(8)])
    assert not np.array_equal(A, B)
    res = stats.ttest_ind(A, B, axis=0, equal_var=False)
    active = (A.std(0) > 0) & (B.std(0) > 0)
    p = res.pvalue[active]
    assert active.sum() > 40
    if np.any(p < 1e-3 / active.sum()):
        folder = _write_failure_images(tmp_path / "render_failures", "two_seeds", A,
                                       B.mean(0), np.nan_to_num(res.statistic))
        pytest.fail(f"profiles from two seed sets differ (min p {p.min():.2e}); images in "
                    f"{folder}")
