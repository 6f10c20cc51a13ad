"""sim.truth: ground truth of the default rig, occlusion, lighting, rod span, meshes."""

import numpy as np
import pandas as pd
import pytest

from calib.model import project
from calib.rig import load_rig
from sim import geometry as geo
from sim.truth import REASONS, ground_truth, rod_mesh_local, rod_meshes

RIG = load_rig()
COLUMNS = ["camera", "translation", "rod", "X_w", "Y_w", "u_true", "visible"]


def _line_of_sight(cam, near_mm, far_mm, offset_mm=0.0):
    """Two rods on the ray from ``cam``'s centre to the field centre, the near one moved
    sideways by ``offset_mm``."""
    c = cam.center_w_mm
    d = -c / np.linalg.norm(c)
    side = np.array([-d[1], d[0]])
    P = np.array([c + near_mm * d + offset_mm * side, c + far_mm * d])
    return pd.DataFrame({"translation": [0, 0], "rod": [0, 1], "X_w": P[:, 0], "Y_w": P[:, 1]})


def test_default_rig_all_56_points_visible_at_the_model_projection():
    truth = ground_truth(RIG)
    assert list(truth.columns[:7]) == COLUMNS
    assert len(truth) == 112 and truth["visible"].all() and (truth["reason"] == "ok").all()
    pos = RIG.target.positions()
    for cam in RIG.cameras:
        t = truth[truth.camera == cam.id].reset_index(drop=True)
        np.testing.assert_array_equal(t[["translation", "rod"]], pos[["translation", "rod"]])
        np.testing.assert_array_equal(t[["X_w", "Y_w"]], pos[["X_w", "Y_w"]])
        np.testing.assert_array_equal(t["Z_w"], 0.0)
        np.testing.assert_allclose(t["u_true"], project(cam, pos.X_w, pos.Y_w),
                                   rtol=1e-12, atol=1e-12)
        assert t["lit_laser1"].all() and t["lit_laser2"].all()


@pytest.mark.parametrize("offset_mm, hidden", [(0.0, True), (4.9, True), (5.1, False)])
def test_occlusion_by_another_rod(offset_mm, hidden):
    cam1 = RIG.cameras[0]
    truth = ground_truth(RIG, _line_of_sight(cam1, 1000.0, 1300.0, offset_mm))
    t1 = truth[truth.camera == 1].set_index("rod")
    assert t1.loc[0, "visible"]                    # the near rod hides nothing of itself
    assert t1.loc[1, "visible"] == (not hidden)
    if hidden:
        assert t1.loc[1, "reason"] == "occluded"
    assert truth[truth.camera == 2]["visible"].all()   # camera 2 sees both from the side


def test_laser_shadow_needs_the_other_laser():
    sh = geo.laser_sheet(RIG.lasers[0])
    P = sh.origin[:2] + np.outer([900.0, 1200.0], sh.aim_dir[:2])
    pos = pd.DataFrame({"translation": 0, "rod": [0, 1], "X_w": P[:, 0], "Y_w": P[:, 1]})
    truth = ground_truth(RIG, pos).set_index(["camera", "rod"])
    assert not truth.loc[(2, 1), "lit_laser1"] and truth.loc[(2, 1), "lit_laser2"]
    assert truth.loc[(2, 1), "visible"]
    dark = RIG.with_overrides({"lasers": [{"id": 2, "power": 0.0}]})
    truth = ground_truth(dark, pos).set_index(["camera", "rod"])
    assert truth.loc[(2, 1), "reason"] == "unlit" and truth.loc[(2, 0), "visible"]


def test_sheets_out_of_the_viewing_plane_leave_rods_unlit():
    one = ground_truth(RIG.with_overrides({"misalignment.laser_offset_mm": [2.0, 0.0]}))
    assert one["visible"].all() and not one["lit_laser1"].any() and one["lit_laser2"].all()
    both = ground_truth(RIG.with_overrides({"misalignment.laser_offset_mm": [2.0, -2.0]}))
    assert (both["reason"] == "unlit").all() and not both["visible"].any()


@pytest.mark.parametrize("factor, lit", [(0.99, True), (1.01, False)])
def test_unlit_threshold_is_half_sheet_plus_half_pixel(factor, lit):
    """One rod at the field centre, laser 2 off: lit iff the offset of sheet 1 is below
    its half thickness there plus half the pixel's height for camera 1."""
    cam = RIG.cameras[0]
    pos = pd.DataFrame({"translation": [0], "rod": [0], "X_w": [0.0], "Y_w": [0.0]})
    sh = geo.laser_sheet(RIG.lasers[0])
    P = np.zeros((1, 3))
    R, t = geo.camera_pose_3d(cam)
    bound = (geo.sheet_half_thickness(sh, P)[0]
             + geo.camera_coords_3d(R, t, P)[0, 2] / (2 * cam.alpha_px))
    rig = RIG.with_overrides({"lasers": [{"id": 2, "power": 0.0}],
                              "misalignment.laser_offset_mm": [factor * bound, 0.0]})
    t1 = ground_truth(rig, pos).query("camera == 1")
    assert bool(t1["visible"].iloc[0]) == lit


def test_tilted_camera_truth_follows_its_plane():
    rig = RIG.with_overrides({"misalignment": {"camera_tilt_pixel_axis_deg": [0.02, 0.0],
                                               "camera_tilt_optical_axis_deg": [0.03, 0.0],
                                               "rod_tilt_deg": 1.0}})
    truth = ground_truth(rig)
    cam = rig.cameras[0]
    R, t = geo.camera_pose_3d(cam, 0.02, 0.03)
    t1 = truth[truth.camera == 1]
    P = t1[["X_w", "Y_w", "Z_w"]].to_numpy()
    np.testing.assert_allclose(geo.camera_coords_3d(R, t, P)[:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(t1["u_true"], geo.project_3d(cam, R, t, P), rtol=1e-12)
    assert np.abs(t1["Z_w"]).max() > 0.1               # the plane really tilts
    t2 = truth[truth.camera == 2]
    assert np.abs(t2["Z_w"]).max() == 0.0
    assert (t2["X_w"].to_numpy() != RIG.target.positions()["X_w"].to_numpy()).all()  # rod tilt


def test_rod_span_and_off_sensor():
    short = RIG.with_overrides({"plate": {"z_mm": -150.0}})
    assert (ground_truth(short)["reason"] == "rod_span").all()
    pos = pd.DataFrame({"translation": 0, "rod": [0], "X_w": [0.0], "Y_w": [-2000.0]})
    reasons = set(ground_truth(RIG, pos)["reason"])
    assert reasons <= {"behind", "off_sensor"} and reasons and reasons <= set(REASONS)


def test_rod_meshes_match_the_rig():
    pos = RIG.target.positions().query("translation == 3")
    meshes = rod_meshes(RIG, pos)
    foot, axis = geo.rod_axes(RIG, pos)
    r = 0.5 * RIG.target.rod_diameter_mm
    for m, f, a in zip(meshes, foot, axis):
        assert m.is_watertight
        v = m.vertices - f
        h = v @ a
        rad = np.linalg.norm(v - h[:, None] * a, axis=1)
        ring = rad > 1e-9
        np.testing.assert_allclose(rad[ring], r, rtol=1e-12)
        assert ring.sum() == 2 * RIG.target.rod_segments
        assert h.min() == pytest.approx(0.0, abs=1e-9)
        assert h.max() == pytest.approx(RIG.target.rod_height_mm)
    local = rod_mesh_local(RIG.target)
    assert local.bounds[0][2] == pytest.approx(-0.5 * RIG.target.rod_height_mm)
    assert len(local.faces) == len(meshes[0].faces)


def test_rod_meshes_are_the_local_mesh_times_the_transforms():
    """What the renderer instantiates (one local mesh, one transform per rod) is bit for
    bit what the ray tests use."""
    rig = RIG.with_overrides({"misalignment": {"rod_tilt_deg": 2.0, "plate_tilt_deg": 1.0}})
    pos = rig.target.positions().query("translation == 1")
    local = rod_mesh_local(rig.target)
    for m, T in zip(rod_meshes(rig, pos), geo.rod_transforms(rig, pos)):
        v = local.vertices @ T[:3, :3].T + T[:3, 3]
        np.testing.assert_allclose(m.vertices, v, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(m.faces, local.faces)


def test_prism_segment_test_matches_trimesh_rays(rng):
    """RodPrisms (numpy clipping, used by ground_truth) agrees with trimesh's ray casts on
    the same meshes, for segments aimed at and around tilted, closely spaced rods."""
    from sim.truth import RodPrisms

    rig = RIG.with_overrides({"misalignment": {"rod_tilt_deg": 2.0, "plate_tilt_deg": 1.0},
                              "target": {"spacing_mm": 14.0}})
    pos = rig.target.positions().query("translation == 2").reset_index(drop=True)
    prisms = RodPrisms(rig, pos)
    meshes = rod_meshes(rig, pos)
    n = 400
    owner = rng.integers(0, len(pos), n)
    origins = rng.uniform([-900, -900, 0], [900, 900, 120], (n, 3))
    targets = prisms.foot[owner] + prisms.axis[owner] * rng.uniform(5, 95, (n, 1))
    got = prisms.blocked(owner, origins, targets)
    d = targets - origins
    length = np.linalg.norm(d, axis=1)
    want = np.zeros(n, bool)
    for m, mesh in enumerate(meshes):
        locs, i_ray, _ = mesh.ray.intersects_location(origins, d / length[:, None],
                                                      multiple_hits=True)
        dist = np.linalg.norm(locs - origins[i_ray], axis=1)
        keep = (owner[i_ray] != m) & (dist < length[i_ray])
        want[np.unique(i_ray[keep])] = True
    assert 0.1 * n < want.sum() < 0.9 * n            # the segments probe both outcomes
    np.testing.assert_array_equal(got, want)
