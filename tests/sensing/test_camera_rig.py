"""The cube rig: its six faces tile the sphere, and the atlas pixel of a point is the pinhole
projection in the face that holds it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from testbed.errors import ConfigError
from testbed.sensing.camera_rig import CubeRig


def _in_face(pose, K, W, p):
    c = (p - pose.position) @ pose.rotation
    if c[2] <= 0:
        return None
    uv = (K @ c)[:2] / c[2]
    return uv if ((uv >= -0.5) & (uv <= W - 0.5)).all() else None


def test_faces_tile_the_sphere_and_atlas_pixels_are_pinhole_projections():
    rig = CubeRig(64, (0.1, 0.0, -0.2))
    R = Rotation.from_euler("zyx", [40, 5, -3], degrees=True).as_matrix()
    body = np.array([3.0, -2.0, 30.0])
    poses = rig.poses(body, R)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(2000, 3))
    pts = poses[0].position + 20 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    atlas = rig.atlas_pixels(poses, pts)
    for p, a in zip(pts, atlas, strict=True):
        hits = [(k, uv) for k, pose in enumerate(poses)
                if (uv := _in_face(pose, rig.K, rig.size, p)) is not None]
        assert hits, "a direction no face sees"
        k = int((a[0] + 0.5) // rig.size)  # face k spans [kW − ½, (k+1)W − ½)
        uv = dict(hits)[k]
        np.testing.assert_allclose(a, uv + np.array([k * rig.size, 0.0]), atol=1e-9)
    # the front face looks along the body x axis, the up face along body z
    np.testing.assert_allclose(poses[0].rotation[:, 2], R[:, 0], atol=1e-12)
    np.testing.assert_allclose(poses[4].rotation[:, 2], R[:, 2], atol=1e-12)
    np.testing.assert_allclose(poses[0].position, body + R @ [0.1, 0.0, -0.2])


def test_bad_face_size():
    with pytest.raises(ConfigError, match="face size"):
        CubeRig(16)
