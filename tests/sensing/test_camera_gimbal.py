"""Gimbal camera on a vehicle: stabilisation, pointing modes, limits, and ground truth of a real
airframe (the ZF-F1200 seen from the M300 in the paper's geometry)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pybullet as pb
import pytest
from scipy.spatial.transform import Rotation

from testbed.errors import ConfigError
from testbed.sensing.camera import azimuth_elevation
from testbed.sensing.gimbal import GimbalCamera, GimbalConfig
from testbed.sim.trajectories import paper_trial
from testbed.sim.vehicle import Vehicle
from testbed.sim.world import World, WorldConfig


@pytest.fixture
def world():
    w = World(WorldConfig(ground_plane=False))
    yield w
    w.close()


def _tilt(world, body, pos, roll, pitch, yaw):
    q = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    pb.resetBasePositionAndOrientation(body, pos, q, physicsClientId=world.client)
    return Rotation.from_quat(q)


def test_stabilised_gimbal_cancels_body_roll_and_pitch(world):
    host = Vehicle(world, "m300", "m300", (0.0, 0.0, 15.0))
    cfg = GimbalConfig(yaw_offset_deg=180.0, pitch_deg=-30.0, mount_offset=(0.1, 0.0, -0.3))
    cam = GimbalCamera(world, "m300", gimbal=cfg)
    rot = _tilt(world, host.body_id, [1.0, 2.0, 15.0], math.radians(15), math.radians(-10),
                math.radians(40))
    pose = cam.pose()
    expect = np.array([1.0, 2.0, 15.0]) + rot.apply([0.1, 0, -0.3])
    np.testing.assert_allclose(pose.position, expect)
    # Oracle: the heading is the azimuth of the body x axis; the optical axis points at heading
    # + 180° and 30° below the horizon, and the image x axis is level (no roll).
    fwd = rot.apply([1.0, 0, 0])
    heading = math.atan2(fwd[1], fwd[0])
    az, el = azimuth_elevation(pose.rotation[:, 2][None])[0]
    assert np.angle(np.exp(1j * (az - heading - math.pi))) == pytest.approx(0, abs=1e-9)
    assert el == pytest.approx(math.radians(-30), abs=1e-12)
    assert pose.rotation[2, 0] == pytest.approx(0, abs=1e-12)
    np.testing.assert_allclose(pose.rotation.T @ pose.rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(pose.rotation) == pytest.approx(1.0)


def test_strapdown_mount_follows_the_body(world):
    host = Vehicle(world, "m300", "m300", (0.0, 0.0, 15.0))
    cfg = GimbalConfig(yaw_offset_deg=20.0, pitch_deg=-45.0, stabilised=False)
    cam = GimbalCamera(world, host.body_id, gimbal=cfg)
    rot = _tilt(world, host.body_id, [0.0, 0.0, 15.0], 0.3, -0.2, 1.0)
    # Oracle: the body-frame optical axis (yaw 20°, pitch −45° in FLU) rotated by the body.
    a, p = math.radians(20), math.radians(-45)
    axis = rot.apply([math.cos(p) * math.cos(a), math.cos(p) * math.sin(a), math.sin(p)])
    np.testing.assert_allclose(cam.pose().rotation[:, 2], axis, atol=1e-12)


def test_look_at_centres_the_target_and_respects_the_tilt_limit(world):
    Vehicle(world, "m300", "m300", (0.0, 0.0, 15.0))
    zf = Vehicle(world, "zf_f1200", "zf", (-8.0, 0.0, 10.0))
    cam = GimbalCamera(world, "m300", gimbal=GimbalConfig(mode="look_at", target="zf"))
    frame = cam.capture()
    target, _ = pb.getBasePositionAndOrientation(zf.body_id, physicsClientId=world.client)
    target = np.asarray(target)
    uv, _ = frame.project(target[None])
    np.testing.assert_allclose(uv[0], [cam.intrinsics.cx, cam.intrinsics.cy], atol=1e-9)
    assert frame.box("m300") is None and frame.box("zf") is not None  # the host is not labelled
    # A point far above: the tilt stops at +30° (H20 limit), azimuth still towards it.
    cam.point_at([10.0, 10.0, 100.0])
    az, el = azimuth_elevation(cam.pose().rotation[:, 2][None])[0]
    assert el == pytest.approx(math.radians(30.0)) and az == pytest.approx(math.pi / 4)
    cam.set_angles(0.5, -0.25)
    assert cam.mode == "fixed"
    with pytest.raises(ConfigError, match="no participant"):
        cam.point_at("ghost")
        cam.pose()


def test_box_of_the_zf_f1200_contains_its_rotor_hubs_in_the_paper_scenario():
    trial = paper_trial(3, seed=0)
    with World() as world:  # with the ground plane, as in the experiments
        vehicles = {v.name: Vehicle(world, v.airframe, v.name, v.position, v.yaw, v.trajectory)
                    for v in trial.vehicles}
        cam = GimbalCamera(world, "m300",
                           gimbal=GimbalConfig(mode="look_at", target="zf_f1200"))
        frame = cam.capture()
        box = frame.box("zf_f1200")
        assert box is not None and box.visible_fraction == 1.0 and not box.truncated
        hubs = vehicles["zf_f1200"].rotor_hub_positions_world()
        uv, _ = frame.project(hubs)
        rvec, tvec = frame.pose.opencv_extrinsics()
        uv_cv, _ = cv2.projectPoints(hubs, rvec, tvec, frame.K, None)
        assert np.max(np.abs(uv - uv_cv.reshape(-1, 2))) < 0.5
        x0, y0, x1, y1 = box.box
        assert np.all((uv[:, 0] > x0) & (uv[:, 0] < x1) & (uv[:, 1] > y0) & (uv[:, 1] < y1))
        # Each hub is the centre of its rotor disc and the camera looks down on the discs, so the
        # hub's pixel shows the ZF-F1200 itself.
        seg = frame.segmentation
        zf_id = vehicles["zf_f1200"].body_id
        assert all(seg[round(v), round(u)] == zf_id for u, v in uv)
        # ~8 m away, 1.2 m wheelbase + 22" props ≈ 1.76 m across: about f·1.76/9.4 ≈ 85 px wide.
        assert 60 < x1 - x0 < 110


def test_bad_gimbal_configs_are_refused(world):
    with pytest.raises(ConfigError, match="mode"):
        GimbalConfig(mode="orbit")
    with pytest.raises(ConfigError, match="pitch_min"):
        GimbalConfig(pitch_min_deg=10, pitch_max_deg=0)
    Vehicle(world, "m300", "m300", (0.0, 0.0, 15.0))
    with pytest.raises(ConfigError, match="needs a target"):
        GimbalCamera(world, "m300", gimbal=GimbalConfig(mode="look_at"))
