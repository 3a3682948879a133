"""Camera maths: H20 intrinsics, projection vs OpenCV, bearings, azimuth/elevation, GL matrices."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pybullet as pb
import pytest

from testbed.errors import ConfigError
from testbed.sensing.camera import (
    CameraIntrinsics,
    CameraPose,
    azimuth_elevation,
    gl_projection_matrix,
    pixel_to_bearing_camera,
    pixel_to_bearing_world,
    project_points,
    yaw_pitch_rotation,
)


def _angle(a, b):
    return math.degrees(math.acos(np.clip(a @ b, -1, 1)))


@pytest.mark.parametrize(("w", "h"), [(640, 480), (1280, 960), (4056, 3040), (800, 600)])
def test_diagonal_fov_is_the_h20_wide_cameras(w, h):
    intr = CameraIntrinsics(width=w, height=h)
    K = intr.K
    # Oracle: the FOV definition — the angle between the rays through opposite image corners
    # (outer pixel edges at −0.5 and W − 0.5 in OpenCV pixel coordinates) is 82.9°.
    a, b = pixel_to_bearing_camera(np.array([[-0.5, -0.5], [w - 0.5, h - 0.5]]), K)
    assert _angle(a, b) == pytest.approx(82.9, abs=1e-9)
    mid = (h - 1) / 2
    left, right = pixel_to_bearing_camera(np.array([[-0.5, mid], [w - 0.5, mid]]), K)
    assert _angle(left, right) == pytest.approx(intr.horizontal_fov_deg, abs=1e-9)
    assert K[0, 0] == K[1, 1] and (K[0, 2], K[1, 2]) == ((w - 1) / 2, (h - 1) / 2)
    if (w, h) == (640, 480):  # by hand: f = 400 px / tan 41.45° = 452.9 px
        assert intr.focal_px == pytest.approx(400 / math.tan(math.radians(41.45)))
        assert intr.vertical_fov_deg == pytest.approx(55.84, abs=0.01)
        assert intr.horizontal_fov_deg == pytest.approx(70.48, abs=0.01)


def _random_pose(rng):
    c = rng.uniform(-20, 20, 3)
    return CameraPose.look_at(c, c + rng.normal(size=3) * 10)


def test_projection_agrees_with_cv2_projectPoints(rng):
    intr = CameraIntrinsics()
    K = intr.K
    n_checked = 0
    for _ in range(20):
        pose = _random_pose(rng)
        # Points spread over (and beyond) the whole field of view, 0.5 to 150 m away.
        uv_true = rng.uniform([-100, -100], [740, 580], size=(200, 2))
        rng_m = rng.uniform(0.5, 150, size=200)
        pts = pose.position + pixel_to_bearing_world(uv_true, K, pose) * rng_m[:, None]
        uv, z = project_points(pts, K, pose)
        rvec, tvec = pose.opencv_extrinsics()
        uv_cv, _ = cv2.projectPoints(pts, rvec, tvec, K, None)
        np.testing.assert_allclose(uv, uv_cv.reshape(-1, 2), atol=0.5)
        assert np.max(np.abs(uv - uv_cv.reshape(-1, 2))) < 1e-6  # in fact to rounding
        np.testing.assert_allclose(uv, uv_true, atol=1e-6)  # bearing ⇄ pixel round trip
        assert np.all(z > 0)
        n_checked += len(pts)
    assert n_checked == 4000
    up = CameraPose.look_at([0, 0, 0], [0, 0, 1])
    behind, _ = project_points(np.array([[0.0, 0.0, -5.0]]), K, up)
    assert np.all(np.isnan(behind))


def test_bearings_and_azimuth_elevation():
    intr = CameraIntrinsics()
    K = intr.K
    yaw, pitch = math.radians(30.0), math.radians(-20.0)
    pose = CameraPose(np.array([1.0, 2.0, 3.0]), yaw_pitch_rotation(yaw, pitch))
    centre = np.array([[intr.cx, intr.cy]])
    np.testing.assert_allclose(pixel_to_bearing_camera(centre, K), [[0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(azimuth_elevation(pixel_to_bearing_world(centre, K, pose)),
                               [[yaw, pitch]], atol=1e-12)
    # Oracle: θ = atan2(dy, dx), φ = asin(dz / r) of the world offset to a point, via its pixel.
    pts = np.array([[10.0, 9.0, 1.0], [12.0, 1.0, -4.0], [5.0, 6.0, 2.5]])
    uv, _ = project_points(pts, K, pose)
    d = pts - pose.position
    expect = np.column_stack([np.arctan2(d[:, 1], d[:, 0]),
                              np.arcsin(d[:, 2] / np.linalg.norm(d, axis=1))])
    np.testing.assert_allclose(azimuth_elevation(pixel_to_bearing_world(uv, K, pose)), expect,
                               atol=1e-9)
    # Image axes: u grows to the camera's right (south of an east-facing camera), v downwards.
    east = CameraPose(np.zeros(3), yaw_pitch_rotation(0.0, 0.0))
    uv, _ = project_points(np.array([[10.0, -1.0, 0.0], [10.0, 0.0, -1.0]]), K, east)
    assert uv[0, 0] > intr.cx and uv[1, 1] > intr.cy


def test_gl_matrices_match_pybullets_own_builders():
    intr = CameraIntrinsics()
    eye, target = [3.0, -2.0, 10.0], [20.0, 5.0, 4.0]
    ours = np.array(CameraPose.look_at(eye, target).view_matrix())
    theirs = np.array(pb.computeViewMatrix(eye, target, [0, 0, 1]))
    np.testing.assert_allclose(ours, theirs, atol=1e-6)  # PyBullet returns float32
    P = np.array(gl_projection_matrix(intr.K, 640, 480, intr.near, intr.far)).reshape(4, 4).T
    Q = np.array(pb.computeProjectionMatrixFOV(intr.vertical_fov_deg, 640 / 480, intr.near,
                                               intr.far)).reshape(4, 4).T
    # Equal except the principal-point column, which carries TinyRenderer's raster offsets:
    # P02 = 1 − 2cx/W = 1/W and P12 = 2(cy + 1)/H − 1 = 1/H for a centred principal point.
    assert P[0, 2] == pytest.approx(1 / 640) and P[1, 2] == pytest.approx(1 / 480)
    P[0, 2] = P[1, 2] = 0.0
    np.testing.assert_allclose(P, Q, rtol=1e-6, atol=1e-6)


def test_bad_intrinsics_are_refused():
    with pytest.raises(ConfigError, match="near"):
        CameraIntrinsics(near=0.0)
    with pytest.raises(ConfigError, match="diagonal_fov"):
        CameraIntrinsics(diagonal_fov_deg=180.0)
    with pytest.raises(ConfigError, match="width"):
        CameraIntrinsics(width=0)
