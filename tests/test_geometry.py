"""sim.geometry: the 3-D pose is Eq. 2; tilts; plane cuts; rod axes; laser sheets."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from calib.model import TABLE1, project
from calib.rig import load_rig
from sim import geometry as geo

RIG = load_rig()
angles = st.floats(-5.0, 5.0)


@pytest.mark.parametrize("cam", TABLE1, ids=["cam1", "cam2"])
def test_untilted_pose_is_eq2(cam):
    R, t = geo.camera_pose_3d(cam)
    s, c, g = math.sin(cam.theta_rad), math.cos(cam.theta_rad), cam.sign
    np.testing.assert_array_equal(R, [[-s, c, 0], [0, 0, g], [g * c, g * s, 0]])
    np.testing.assert_array_equal(t, [cam.tx_mm, 0, cam.tz_mm])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(geo.camera_center(R, t)[:2], cam.center_w_mm, rtol=1e-14)
    assert geo.camera_center(R, t)[2] == 0.0


@pytest.mark.parametrize("cam", TABLE1, ids=["cam1", "cam2"])
def test_project_3d_equals_model_in_the_plane(cam, rng):
    X = rng.uniform(-600, 600, 500)
    Y = rng.uniform(-500, 500, 500)
    R, t = geo.camera_pose_3d(cam)
    u3 = geo.project_3d(cam, R, t, np.c_[X, Y, np.zeros_like(X)])
    u2 = project(cam, X, Y)
    np.testing.assert_allclose(u3, u2, rtol=1e-12, atol=1e-12)
    # the untilted camera ignores Z_w in u (it only decides whether the pixel sees the point)
    u_up = geo.project_3d(cam, R, t, np.c_[X, Y, np.full_like(X, 7.0)])
    np.testing.assert_allclose(u_up, u2, rtol=1e-12, atol=1e-12)
    assert geo.in_pixel_height(cam, R, t, np.c_[X, Y, np.zeros_like(X)]).all()
    assert not geo.in_pixel_height(cam, R, t, np.c_[X, Y, np.full_like(X, 7.0)]).any()


@given(a=angles, b=angles)
def test_tilts_rotate_about_the_centre(a, b):
    for cam in TABLE1:
        R0, t0 = geo.camera_pose_3d(cam)
        R, t = geo.camera_pose_3d(cam, a, b)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(geo.camera_center(R, t), geo.camera_center(R0, t0), atol=1e-9)
        # angle between the viewing-plane normals: Q = Rx(a) Rz(b) gives cos a cos b
        assert R[1] @ R0[1] == pytest.approx(math.cos(math.radians(a)) * math.cos(math.radians(b)),
                                             abs=1e-12)


@pytest.mark.parametrize("cam", TABLE1, ids=["cam1", "cam2"])
def test_tilt_axes_and_signs(cam):
    R0, _ = geo.camera_pose_3d(cam)
    Ra, _ = geo.camera_pose_3d(cam, tilt_pixel_axis_deg=1.0)
    Rb, _ = geo.camera_pose_3d(cam, tilt_optical_axis_deg=1.0)
    np.testing.assert_allclose(Ra[0], R0[0], atol=1e-15)     # pixel axis X_c unchanged
    np.testing.assert_allclose(Rb[2], R0[2], atol=1e-15)     # optical axis Z_c unchanged
    # documented sign: a positive pixel-axis tilt turns the optical axis towards -s_k Y_c0,
    # i.e. world Z_w component -s_k sin(tilt) (camera 1 looks down, camera 2 up)
    assert Ra[2, 2] == pytest.approx(-cam.sign * math.sin(math.radians(1.0)), rel=1e-12)


@given(a=angles, b=angles, tilt=st.floats(0, 10), az=st.floats(-180, 180),
       ptilt=st.floats(0, 10), paz=st.floats(-180, 180))
def test_plane_cut_lies_in_plane_and_on_axis(a, b, tilt, az, ptilt, paz):
    rig = RIG.with_overrides({"misalignment": {
        "rod_tilt_deg": tilt, "rod_tilt_azimuth_deg": az,
        "plate_tilt_deg": ptilt, "plate_tilt_azimuth_deg": paz}})
    pos = rig.target.positions()
    foot, axis = geo.rod_axes(rig, pos)
    for cam in rig.cameras:
        R, t = geo.camera_pose_3d(cam, a, b)
        P = geo.viewing_plane_cut(R, t, foot, axis)
        n, c = geo.viewing_plane(R, t)
        np.testing.assert_allclose((P - c) @ n, 0.0, atol=1e-9)
        np.testing.assert_allclose(np.cross(P - foot, axis), 0.0, atol=1e-9)
        np.testing.assert_allclose(geo.camera_coords_3d(R, t, P)[:, 1], 0.0, atol=1e-9)


def test_rod_axes_default_and_tilts():
    pos = RIG.target.positions()
    foot, axis = geo.rod_axes(RIG, pos)
    np.testing.assert_array_equal(foot, np.c_[pos.X_w, pos.Y_w, np.full(len(pos), -50.0)])
    np.testing.assert_array_equal(axis, np.tile([0.0, 0.0, 1.0], (len(pos), 1)))
    rig = RIG.with_overrides({"misalignment": {"rod_tilt_deg": 3.0, "rod_tilt_azimuth_deg": 90.0,
                                               "plate_tilt_deg": 2.0}})
    foot, axis = geo.rod_axes(rig, pos)
    n_plate = geo.plate_to_world(rig)[:3, :3] @ [0, 0, 1]
    assert math.degrees(math.acos(n_plate[2])) == pytest.approx(2.0)
    np.testing.assert_allclose(np.degrees(np.arccos(axis @ n_plate)), 3.0)
    centre = np.array([0.0, 0.0, -50.0])
    np.testing.assert_allclose((foot - centre) @ n_plate, 0.0, atol=1e-9)   # feet on the plate
    T = geo.rod_transforms(rig, pos["X_w"], pos["Y_w"])
    np.testing.assert_allclose(T[:, :3, 3], foot + 50.0 * axis, atol=1e-12)   # the middle
    np.testing.assert_allclose(T[:, :3, 2], axis, atol=1e-12)


def test_laser_sheet_default_offset_tilt():
    las = RIG.lasers[0]
    sh = geo.laser_sheet(las)
    np.testing.assert_array_equal(sh.normal, [0, 0, 1])
    np.testing.assert_array_equal(sh.origin, las.position_mm)
    aim = np.array(las.aim_mm)
    assert geo.sheet_half_thickness(sh, aim[None])[0] == pytest.approx(0.5 * las.thickness_mm)
    assert geo.sheet_distance(sh, aim[None])[0] == 0.0
    assert geo.in_fan(sh, aim[None])[0]
    off = geo.laser_sheet(RIG.with_overrides({"misalignment.laser_offset_mm": [1.5, 0]}).lasers[0])
    assert geo.sheet_distance(off, aim[None])[0] == pytest.approx(-1.5)
    til = geo.laser_sheet(RIG.with_overrides({"misalignment.laser_tilt_deg": [2.0, 0]}).lasers[0])
    assert math.degrees(math.acos(til.normal[2])) == pytest.approx(2.0)
    np.testing.assert_allclose(til.aim_dir, sh.aim_dir)
    assert geo.sheet_distance(til, aim[None])[0] == pytest.approx(0.0, abs=1e-9)
    # outside the fan: behind the laser, or far to the side
    behind = 2 * sh.origin - aim
    side = sh.origin + 100 * sh.aim_dir + 200 * sh.fan_dir
    assert not geo.in_fan(sh, np.stack([behind, side])).any()
