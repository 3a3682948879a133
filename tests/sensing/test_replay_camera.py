"""The replay's image formation: background geometry and the composited target's ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from testbed.errors import AssetError
from testbed.sensing.camera import CameraIntrinsics, CameraPose, project_points
from testbed.sensing.render import BodyRenderer, TargetSpec
from testbed.sensing.replay_camera import ReplayCamera
from testbed.sim.airframe import load_airframe
from testbed.sim.state import VehicleState


def test_replay_frame_boxes_the_target_where_it_projects():
    intr = CameraIntrinsics()
    af = load_airframe("zf_f1200")
    cam = ReplayCamera({"zf_f1200": af}, intr.K, intr.width, intr.height, seed=5)
    try:
        pose = CameraPose.look_at([0.0, 0.0, 15.0], [8.0, 1.0, 11.0])
        st = VehicleState("zf_f1200", 0.0, np.array([8.0, 1.0, 11.0]), np.zeros(3),
                          np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3))
        frame = cam.capture(0.0, pose, {"zf_f1200": st})
    finally:
        cam.close()
    assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
    (box,) = frame.truth
    x0, y0, x1, y1 = box.box
    hubs = st.position + af.rotor_positions  # level attitude: body = world axes
    uv, z = project_points(np.vstack([st.position, hubs]), intr.K, pose)
    assert (z > 0).all()
    # every rotor hub and the body centre project inside the composited coverage's box
    assert (uv[:, 0] >= x0).all() and (uv[:, 0] <= x1).all()
    assert (uv[:, 1] >= y0).all() and (uv[:, 1] <= y1).all()
    # and the box is about as wide as the span at that range (f·S/r, ±25 % for the view angle)
    r = float(np.linalg.norm(st.position - pose.position))
    expected = intr.focal_px * af.span_m / r
    assert 0.6 * expected <= max(x1 - x0, y1 - y0) <= 1.25 * expected
    assert box.visible_fraction > 0.95


def test_nearer_vehicle_occludes_the_farther_one_in_the_truth():
    intr = CameraIntrinsics()
    afs = {"near": load_airframe("zf_f1200"), "far": load_airframe("m300")}
    cam = ReplayCamera(afs, intr.K, intr.width, intr.height, seed=1)
    try:
        pose = CameraPose.look_at([0.0, 0.0, 10.0], [10.0, 0.0, 10.0])
        q = np.array([0.0, 0.0, 0.0, 1.0])
        states = {"near": VehicleState("near", 0.0, np.array([8.0, 0.0, 10.0]), np.zeros(3), q,
                                       np.zeros(3)),
                  "far": VehicleState("far", 0.0, np.array([16.0, 0.0, 10.0]), np.zeros(3), q,
                                      np.zeros(3))}
        frame = cam.capture(0.0, pose, states)
        alone = cam.capture(0.0, pose, {"far": states["far"]})
    finally:
        cam.close()
    vis = {b.name: b.visible_fraction for b in frame.truth}
    assert vis["near"] > 0.95
    # seen edge-on along the same line of sight, the nearer hex hides most of the farther quad
    assert vis.get("far", 0.0) < 0.5
    (far_alone,) = alone.truth
    assert far_alone.visible_fraction > 0.95


def test_body_renderer_names_a_missing_urdf(tmp_path):
    spec = TargetSpec("ghost", 0, tmp_path / "ghost.urdf", 1.0)
    with pytest.raises(AssetError, match="ghost"):
        BodyRenderer((spec,), CameraIntrinsics().K, 640, 480, supersample_target_px=96,
                     max_supersample=8, near_clip_m=0.05)


def test_a_close_body_at_the_edge_of_a_wide_view_gets_a_bounded_window():
    """A hex 1.2 m from a 90° camera, 23° off its axis: its bounding sphere spans ±65° about that
    direction, so the window's far corners lie 88° off the axis and project ≈ 29 focal lengths
    out; the window stays within one frame beyond each edge, and the body is still in it."""
    from testbed.sensing.camera_rig import CubeRig

    af = load_airframe("zf_f1200")
    rig = CubeRig(128)
    spec = TargetSpec(af.name, 0, af.urdf_path, float(af.span_m))
    r = BodyRenderer((spec,), rig.K, 128, 128, supersample_target_px=96, max_supersample=8,
                     near_clip_m=0.05)
    try:
        pose = rig.poses(np.zeros(3), np.eye(3))[0]  # the front face looks along +x (east)
        ang = math.radians(23)
        pos = 1.2 * np.array([math.cos(ang), math.sin(ang), 0.0])
        out = r.render_body(r.bodies[(af.name, 1.0)], 0.5 * af.span_m * 1.15, pos,
                            np.array([0.0, 0.0, 0.0, 1.0]), pose.rotation, pose.position,
                            {"lightDirection": [0, 0, 1]})
    finally:
        r.close()
    assert out is not None
    u0, v0, _prem, a = out
    h, w = a.shape
    assert u0 >= -128 and v0 >= -128 and u0 + w <= 256 and v0 + h <= 256
    inside = a[max(0, -v0):128 - v0, max(0, -u0):128 - u0]
    assert inside.sum() > 0  # the body reaches into the frame
