"""The model of the detected rod centre (calib.rod_bias) and the laser description (calib.lasers).

Geometry of the hand-built scenes: camera 1 with theta = 0 and tx = 0 looks along +X_w
from X_w = -tz, so its optical axis is the X_w axis and X_c = Y_w (docs/conventions.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.errors import InputError, RigError
from calib.lasers import Illumination, Laser, illumination_from_rig, read_illumination
from calib.model import TABLE1, CameraParams
from calib.rig import rig_from_dict
from calib.rod_bias import predict_image, predict_profile
from calib.synthetic import target_points


def axis_camera(tz_mm=1500.0, alpha_px=1400.0, k1=0.0, u0_px=1023.3):
    return CameraParams(id=1, alpha_px=alpha_px, u0_px=u0_px, theta_deg=0.0, tx_mm=0.0,
                        tz_mm=tz_mm, k1=k1)


def laser(lid, x, y, aim=(0.0, 0.0), thickness_mm=1.0, fan_deg=60.0):
    return Laser(id=lid, position_mm=(x, y, 0.0), aim_mm=(aim[0], aim[1], 0.0),
                 fan_deg=fan_deg, thickness_mm=thickness_mm)


def lit_arc_centroid(beta_rad):
    """x̄ / R of a rod lit by parallel light at angle beta from the view (docs/detection.md)."""
    b = beta_rad
    return (2.0 / 3.0) * math.sin(b) * (1 + math.cos(b)) / (math.sin(b) + (math.pi - b)
                                                             * math.cos(b))


def test_isolated_rod_on_the_bisector_has_no_bias():
    # u0 on a pixel centre: the profile, and so the detector's integer window, is symmetric
    cam = axis_camera(u0_px=1024.0)
    ill = Illumination((laser(1, -1000.0, 600.0), laser(2, -1000.0, -600.0)), 10.0)
    res = predict_image(cam, [0.0], [0.0], ill)
    assert res.found[0]
    assert abs(res.bias_px[0]) < 1e-9
    # one laser alone gives a clear bias, so the symmetric case is not trivially zero
    one = predict_image(cam, [0.0], [0.0], Illumination(ill.lasers[:1], 10.0))
    assert one.bias_px[0] > 0.3


@pytest.mark.parametrize("estimator", ["centroid", "gaussian"])
def test_mirror_symmetry(estimator):
    # mirroring the scene about the optical axis (Y_w -> -Y_w) mirrors every bias
    cam = axis_camera(k1=-0.05, u0_px=1024.0)
    X = np.array([-300.0, -150.0, 0.0, 200.0])
    Y = np.array([-40.0, 35.0, 10.0, -25.0])
    las = (laser(1, -900.0, 700.0, thickness_mm=1.2), laser(2, -1100.0, -300.0))
    mir = tuple(laser(m.id, m.position_mm[0], -m.position_mm[1], thickness_mm=m.thickness_mm)
                for m in las)
    a = predict_image(cam, X, Y, Illumination(las, 10.0, estimator=estimator))
    b = predict_image(cam, X, -Y, Illumination(mir, 10.0, estimator=estimator))
    assert np.all(a.found) and np.all(b.found)
    assert np.all(np.abs(a.bias_px) > 0.02)
    np.testing.assert_allclose(b.bias_px, -a.bias_px, atol=1e-7)


def test_shadow_only_when_a_neighbour_is_in_the_laser_path():
    cam = axis_camera()
    ill = Illumination((laser(1, -600.0, 1200.0),), 10.0)
    alone = predict_image(cam, [0.0], [0.0], ill).bias_px[0]
    # a neighbour beyond the rod (away from the laser), clear of the sight line
    behind = predict_image(cam, [0.0, 60.0], [0.0, -120.0], ill)
    assert behind.bias_px[0] == pytest.approx(alone, abs=1e-12)
    # a neighbour on the laser's ray to the rod, shifted to shade part of its lit arc
    d = np.array([-600.0, 1200.0]) / math.hypot(600.0, 1200.0)
    p = 150.0 * d + 6.0 * np.array([d[1], -d[0]])
    shaded = predict_image(cam, [0.0, p[0]], [0.0, p[1]], ill)
    assert abs(shaded.bias_px[0] - alone) > 0.05


@pytest.mark.parametrize("beta_deg", [10.0, 30.0, 60.0, 100.0, 150.0])
def test_no_neighbour_limit_is_the_lit_arc_centroid(beta_deg):
    # far camera and far laser: parallel view and light, sheet thicker than the pixel
    tz = 1.0e5
    cam = axis_camera(tz_mm=tz, alpha_px=1.4e5, u0_px=1024.0)
    b = math.radians(beta_deg)
    far = 1.0e7
    las = laser(1, -far * math.cos(b), far * math.sin(b), thickness_mm=10.0, fan_deg=10.0)
    R = 5.0
    res = predict_image(cam, [0.0], [0.0], Illumination((las,), 2 * R, psf_sigma_px=0.8),
                        n_arc=512)
    expected = cam.alpha_px / tz * R * lit_arc_centroid(b)      # 0.5 ... 6.7 px
    # left: perspective (R / tz = 5e-5), the quadrature and the detector's 2 % window cut
    assert res.bias_px[0] == pytest.approx(expected, abs=2e-4)


def moved_lasers_illumination():
    # the validation's "lasers_moved" rig (experiments/bias_validation.py): each laser
    # moved by ~300 mm; its translation 0 has a rod whose spot splits into two humps
    from calib.rig import load_rig
    return illumination_from_rig(load_rig(overrides={"lasers": [
        {"id": 1, "position_mm": [-1200.0, -760.0, 0.0]},
        {"id": 2, "position_mm": [1475.0, -300.0, 0.0]}]}))


@pytest.mark.parametrize("which", ["default", "lasers_moved"])
def test_fast_path_equals_the_detector_on_the_predicted_line(which):
    ill = (read_illumination("scenes/default.toml") if which == "default"
           else moved_lasers_illumination())
    pos = target_points()
    for cam in TABLE1:
        for _, g in pos.groupby("translation"):
            a = predict_image(cam, g["X_w"], g["Y_w"], ill)
            b = predict_image(cam, g["X_w"], g["Y_w"], ill, path="detect")
            np.testing.assert_allclose(a.bias_px, b.bias_px, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(a.ambiguous, b.ambiguous)


def test_quadrature_converges():
    ill = read_illumination("scenes/default.toml")
    g = target_points().query("translation == 0")
    coarse = predict_image(TABLE1[1], g["X_w"], g["Y_w"], ill).bias_px
    fine = predict_image(TABLE1[1], g["X_w"], g["Y_w"], ill, n_arc=1024).bias_px
    assert np.max(np.abs(coarse - fine)) < 2e-3


def test_profile_is_non_negative_and_flux_independent_of_psf():
    cam = TABLE1[0]
    ill = read_illumination("scenes/default.toml")
    lo, p = predict_profile(cam, [0.0, 100.0], [0.0, 0.0], ill)
    lo2, p2 = predict_profile(cam, [0.0, 100.0], [0.0, 0.0],
                              Illumination(ill.lasers, 10.0, psf_sigma_px=1.5))
    assert p.min() >= 0 and p.sum() > 0
    assert p2.sum() == pytest.approx(p.sum(), rel=1e-9)


# -- the laser description -----------------------------------------------------------------
def test_default_rig_round_trips_through_the_model_file_block():
    ill = read_illumination("scenes/default.toml")
    assert [la.id for la in ill.lasers] == [1, 2]
    assert ill.lasers[0].position_mm == (-1370.0, -510.0, 0.0)
    assert ill.rod_diameter_mm == 10.0 and ill.psf_sigma_px == 0.8
    assert Illumination.from_dict(ill.to_dict()) == ill


@pytest.mark.parametrize("change, match", [
    (lambda d: (d.update(lasers=[]), d["misalignment"].update(laser_offset_mm=[],
                                                              laser_tilt_deg=[])),
     "no lasers given"),
    (lambda d: d["target"].update(rod_diameter_mm=0.0), "rod_diameter_mm must be > 0"),
    (lambda d: d["target"].update(rod_diameter_mm=-3.0), "rod_diameter_mm must be > 0"),
    (lambda d: d["lasers"][0].update(position_mm=[-1370.0, -510.0, -60.0]), "behind the plate"),
    (lambda d: d["lasers"][1].update(thickness_mm=0.0), "thickness_mm must be > 0"),
    (lambda d: d["lasers"][1].update(fan_deg=200.0), "fan_deg"),
    (lambda d: d["lasers"][1].update(aim_mm=[1275.0, -515.0, 0.0]), "aim_mm must differ"),
    (lambda d: d["lasers"][0].pop("position_mm"), "position_mm"),
])
def test_bad_rig_is_one_clear_error(change, match):
    import tomllib
    with open("scenes/default.toml", "rb") as f:
        d = tomllib.load(f)
    change(d)
    with pytest.raises(InputError, match=match):
        illumination_from_rig(rig_from_dict(d))


def test_render_folder_rig_json_reads_the_manifest_beside_it(tmp_path):
    import json
    import tomllib
    with open("scenes/default.toml", "rb") as f:
        rig = tomllib.load(f)
    from calib.modelfile import cameras_to_json
    cameras_to_json(TABLE1, tmp_path / "rig.json")          # as `linescan render` writes it
    (tmp_path / "manifest.json").write_text(json.dumps({"rig": rig}))
    assert read_illumination(tmp_path / "rig.json") == read_illumination("scenes/default.toml")
    (tmp_path / "manifest.json").unlink()
    with pytest.raises(RigError, match="no rig in it"):
        read_illumination(tmp_path / "rig.json")


# -- against a rendering --------------------------------------------------------------------
@pytest.mark.render
@pytest.mark.slow
def test_model_matches_a_rendered_placement_of_the_shadowed_row():
    # The row nearest the lasers (translation 0, Y_w = -400), where neighbour shadowing
    # drives the bias to ~1 px. At 4096 spp the Monte Carlo noise of one rendered centre is
    # ~0.0125 px (0.05 px at 256 spp, / sqrt(16)), so 16 rods give an RMS near that and a
    # max below ~4 sigma; the bounds are our targets for the model (0.03 px RMS, 0.1 px max).
    from calib.rig import load_rig
    from calib.rod_bias import detect_profile
    from sim.render import render_cameras
    from sim.truth import ground_truth

    rig = load_rig()
    ill = illumination_from_rig(rig)
    g = rig.target.positions().query("translation == 0").reset_index(drop=True)
    lines = render_cameras(rig, [g[["X_w", "Y_w"]].to_numpy()], (1, 2), spp=4096)
    truth = ground_truth(rig, g)
    err, rendered = [], []
    for cam in rig.cameras:
        u_true = truth[truth["camera"] == cam.id].sort_values("rod")["u_true"].to_numpy()
        det = detect_profile(cam, lines[cam.id][0], g["X_w"], g["Y_w"], ill.rod_diameter_mm)
        pred = predict_image(cam, g["X_w"], g["Y_w"], ill)
        keep = det["found"].to_numpy() & ~det["ambiguous"].to_numpy()
        rendered.append((det["u_px"].to_numpy() - u_true)[keep])
        err.append((pred.bias_px - (det["u_px"].to_numpy() - u_true))[keep])
    err, rendered = np.concatenate(err), np.concatenate(rendered)
    assert len(err) >= 14 and np.max(np.abs(rendered)) > 0.5   # the effect is there
    assert np.sqrt(np.mean(err**2)) < 0.03
    assert np.max(np.abs(err)) < 0.1


def test_a_faint_rod_beside_a_bright_one_goes_to_the_detector_not_an_index_error():
    """The misalignment sweep's case (laser 1's sheet 1 mm off the plane, point 9 trial 1):
    rods half out of the sheet have faint tails under their bright neighbours' spots, so
    the line's maximum over a rod's tail is the neighbour's and the fast path's window came
    out empty (IndexError). Such a rod is now the detector's call (the predicted line run
    through ``detect_line``), as split or sliver spots already were."""
    cam = CameraParams(id=1, alpha_px=1428.2913615020645, u0_px=1105.7286559208853,
                       theta_deg=29.994573778131883, tx_mm=-141.27488575482988,
                       tz_mm=1445.1377859592856, k0=0.039261580459257484,
                       k1=0.021654793420429575, k2=-0.6101738761031943, width_px=2048)
    ill = Illumination(lasers=(
        Laser(id=1, position_mm=(-1370.0, -510.0, 0.0), aim_mm=(0.0, 0.0, 0.0), fan_deg=60.0,
              thickness_mm=1.0, power=1.0, offset_mm=1.0),
        Laser(id=2, position_mm=(1275.0, -515.0, 0.0), aim_mm=(0.0, 0.0, 0.0), fan_deg=60.0,
              thickness_mm=1.0, power=1.0, offset_mm=0.0)),
        rod_diameter_mm=10.0, psf_sigma_px=0.8, estimator="centroid")
    X, Y = -200.0 + 100.0 * np.arange(8), np.full(8, -360.0)
    fast = predict_image(cam, X, Y, ill)
    slow = predict_image(cam, X, Y, ill, path="detect")
    np.testing.assert_array_equal(fast.bias_px, slow.bias_px)      # the fallback is that path
    assert np.isfinite(fast.bias_px).sum() >= 4


@pytest.mark.parametrize("finish", ["metal0.2", "plastic0.2"])
def test_the_detection_does_not_depend_on_where_the_line_is_cropped(finish):
    # The model detects on its predicted line cropped around the rods (offset_px: the
    # crop's first pixel). The same line over the whole sensor gives the same centres and
    # flags: the spots' windows meet the predictions in sensor pixels (a window left in the
    # crop's index flagged "two rods in one window" by the wrong pixels).
    from calib.rod_bias import CROP_MARGIN_PX, detect_profile
    from tests.bias_reference import illuminations, images
    ill = illuminations()[finish]
    d = ill.rod_diameter_mm
    flagged = 0
    for X, Y in images()[:7]:
        for cam in TABLE1:
            lo, prof = predict_profile(cam, X, Y, ill)
            full = np.zeros(cam.width_px)
            i0, i1 = max(lo, 0), min(lo + prof.size, cam.width_px)
            full[i0:i1] = prof[i0 - lo:i1 - lo]
            a, b = max(i0 - CROP_MARGIN_PX, 0), min(i1 + CROP_MARGIN_PX, cam.width_px)
            whole = detect_profile(cam, full, X, Y, d)
            part = detect_profile(cam, full[a:b], X, Y, d, offset_px=a)
            model = predict_image(cam, X, Y, ill)          # the compiled detector
            for got in (part, model):
                found = np.asarray(got.found if got is model else got["found"], bool)
                amb = np.asarray(got.ambiguous if got is model else got["ambiguous"], bool)
                u = np.asarray(got.u_detected_px if got is model else got["u_px"], float)
                np.testing.assert_array_equal(found, whole["found"].to_numpy(bool))
                np.testing.assert_array_equal(amb, whole["ambiguous"].to_numpy(bool))
                np.testing.assert_allclose(u, whole["u_px"].to_numpy(float), rtol=0,
                                           atol=1e-9, equal_nan=True)
            flagged += int(whole["ambiguous"].sum())
    assert flagged > 0


@pytest.mark.parametrize("finish", ["matte", "plastic0.2"])
def test_a_rod_nearly_in_a_cameras_plane_has_no_spot_not_a_memory_error(finish):
    """A rod 1.3 mm in front of camera 1's plane projects to u ~ -5e11 px: its samples lie
    beyond FAR_PX and are dropped, so the model finds no spot (NaN); a rod in view beside it
    keeps its spot (lit by laser 2: the first rod stands in front of laser 1). (Before: a
    profile over the samples' whole span, a MemoryError.) measure --correct-bias then
    counts such a pair as unpredicted."""
    from calib.model import camera_coords, project
    from tests.bias_reference import illuminations
    ill = illuminations()[finish]
    cam = TABLE1[0]
    _, Z_c = camera_coords(cam, np.array([-1367.0]), np.array([-510.0]))
    assert 0 < Z_c[0] < 2 and abs(project(cam, [-1367.0], [-510.0])[0]) > 1e11
    r = predict_image(cam, [-1367.0, 0.0], [-510.0, 0.0], ill)
    assert np.isnan(r.bias_px[0]) and not r.found[0]
    assert np.isfinite(r.bias_px[1]) and r.found[1]
