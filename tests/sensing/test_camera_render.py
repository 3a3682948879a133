"""Rendering ground truth: TinyRenderer images land where the projection says; boxes, depth,
visible fraction, occlusion and truncation against an analytic ray-casting oracle."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from scipy.spatial.transform import Rotation

from testbed.sensing.camera import Camera, CameraIntrinsics, CameraPose, pixel_to_bearing_world
from testbed.sim.world import World, WorldConfig

W, H = 640, 480


@pytest.fixture
def world():
    w = World(WorldConfig(ground_plane=False))  # no ground: 5 ms renders instead of 50
    yield w
    w.close()


def _box(world, half, pos, quat=(0, 0, 0, 1), owner=None, rgba=(0.8, 0.1, 0.1, 1)):
    c = world.client
    vs = pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(half), rgbaColor=list(rgba),
                              physicsClientId=c)
    b = pb.createMultiBody(0, -1, vs, basePosition=list(pos), baseOrientation=list(quat),
                           physicsClientId=c)
    if owner:
        world.claim_body(b, owner)
    return b


def _pixel_rays(pose, K, u_range=(0, W), v_range=(0, H)):
    vv, uu = np.mgrid[v_range[0]:v_range[1], u_range[0]:u_range[1]]
    uv = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    return uv, pixel_to_bearing_world(uv, K, pose)


def _ray_box(origin, rays, half, pos, quat=(0, 0, 0, 1)):
    """Oracle: slab test of rays from ``origin`` against an oriented box → entry distance or inf."""
    R = Rotation.from_quat(quat).as_matrix()
    o = (origin - np.asarray(pos)) @ R
    d = rays @ R
    half = np.asarray(half)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / d, (half - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmax > 0)
    return np.where(hit, np.maximum(tmin, 0), np.inf)


def test_rendered_box_matches_ray_cast_pixel_for_pixel_and_depth_in_metres(world, rng):
    cam = Camera(world)
    K = cam.intrinsics.K
    half = np.array([0.4, 0.3, 0.25])
    b = _box(world, half, [15, 0, 10], owner="target")
    pose = CameraPose.look_at([0, 0, 10], [15, 0, 10])
    uv, rays = _pixel_rays(pose, K)
    for _ in range(6):
        d = rng.uniform(6, 25)
        p = np.array([d, d * rng.uniform(-0.6, 0.6), 10 + d * rng.uniform(-0.4, 0.4)])
        q = Rotation.from_rotvec(rng.normal(size=3)).as_quat()
        pb.resetBasePositionAndOrientation(b, p, q, physicsClientId=world.client)
        frame = cam.capture(pose, visibility=False)
        mask = frame.segmentation.ravel() == b
        t_hit = _ray_box(pose.position, rays, half, p, q)
        oracle = np.isfinite(t_hit)
        # A pixel is in the mask iff its centre ray (from K) hits the box: a pixel can differ only
        # where a box edge passes within rounding of its centre (measure zero) — allow 2.
        assert oracle.sum() > 100
        assert np.sum(mask ^ oracle) <= 2
        # Depth: z = t·(ray · optical axis); float32 z-buffer resolution near z is
        # z²·2⁻²⁴/near ≈ 6e-4 m at 25 m, so 2 mm.
        both = mask & oracle
        z_oracle = t_hit[both] * (rays[both] @ pose.rotation[:, 2])
        np.testing.assert_allclose(frame.depth.ravel()[both], z_oracle, atol=2e-3)
        assert np.all(np.isinf(frame.depth.ravel()[~mask]))
        # The box is the tight hull of those pixels in pixel-edge coordinates.
        box = frame.box("target").box
        sel = uv[oracle]
        assert box == (sel[:, 0].min() - 0.5, sel[:, 1].min() - 0.5,
                       sel[:, 0].max() + 0.5, sel[:, 1].max() + 0.5)


def test_sphere_centroid_lands_on_its_projected_centre(world, rng):
    cam = Camera(world)
    r = 0.3
    vs = pb.createVisualShape(pb.GEOM_SPHERE, radius=r, physicsClientId=world.client)
    s = pb.createMultiBody(0, -1, vs, physicsClientId=world.client)
    pose = CameraPose.look_at([0, 0, 10], [1, 0, 10])
    for _ in range(8):
        d = rng.uniform(10, 20)
        p = np.array([d, d * rng.uniform(-0.4, 0.4), 10 + d * rng.uniform(-0.3, 0.3)])
        pb.resetBasePositionAndOrientation(s, p, [0, 0, 0, 1], physicsClientId=world.client)
        frame = cam.capture(pose, visibility=False)
        rows, cols = np.nonzero(frame.segmentation == s)
        uv, _ = frame.project(p[None])
        # Tolerance 1 px: an off-axis sphere's image is an ellipse whose centre sits outward of
        # the projected centre by ≈ f·ρ²·tanα·sec²α (ρ = r/d ≤ 0.03, tanα ≤ 0.5: ≤ 0.3 px), plus
        # the tessellation of PyBullet's sphere mesh and pixel quantisation of ~300–1500 pixels.
        assert np.hypot(cols.mean() - uv[0, 0], rows.mean() - uv[0, 1]) < 1.0


def test_links_of_a_body_and_bodies_of_an_owner_merge_into_one_box(world):
    c = world.client
    vs = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.2, 0.2, 0.2], physicsClientId=c)
    # A base with two links 1.5 m to either side (fixed joints).
    body = pb.createMultiBody(
        0, -1, vs, basePosition=[15, 0, 10],
        linkMasses=[0, 0], linkCollisionShapeIndices=[-1, -1], linkVisualShapeIndices=[vs, vs],
        linkPositions=[[0, 1.5, 0], [0, -1.5, 0]], linkOrientations=[[0, 0, 0, 1]] * 2,
        linkInertialFramePositions=[[0, 0, 0]] * 2,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
        linkParentIndices=[0, 0], linkJointTypes=[pb.JOINT_FIXED] * 2,
        linkJointAxis=[[0, 0, 1]] * 2, physicsClientId=c)
    world.claim_body(body, "rig")
    extra = _box(world, [0.2, 0.2, 0.2], [15, 0, 12], owner="rig")
    other = _box(world, [0.2, 0.2, 0.2], [15, 0, 7], owner="other")
    _box(world, [0.2, 0.2, 0.2], [15, 3, 7])  # unowned: no box
    frame = Camera(world).capture(CameraPose.look_at([0, 0, 10], [15, 0, 10]))
    assert [b.name for b in frame.boxes] == ["other", "rig"]
    rig = frame.box("rig")
    assert set(rig.body_ids) == {body, extra} and frame.box("other").body_ids == (other,)
    seg = frame.segmentation
    for part in (body, extra):
        rows, cols = np.nonzero(seg == part)
        assert rig.box[0] < cols.min() and cols.max() < rig.box[2]
        assert rig.box[1] < rows.min() and rows.max() < rig.box[3]
    assert rig.pixels == np.sum((seg == body) | (seg == extra))
    # The side links are in the mask under the base's id: all three cubes, ~3× one cube.
    uv, _ = frame.project(np.array([[15, 1.5, 10], [15, -1.5, 10]]))
    for u, v in uv:
        assert seg[round(v), round(u)] == body


def test_visible_fraction_and_occlusion_against_ray_casting(world):
    cam = Camera(world)
    K = cam.intrinsics.K
    pose = CameraPose.look_at([0, 0, 10], [20, 0, 10])
    t_half, o_half = [0.5, 0.8, 0.6], [0.3, 0.5, 1.0]
    _box(world, t_half, [20, 0, 10], owner="target")
    _box(world, o_half, [10, 0.6, 10], owner="occluder", rgba=(0.1, 0.1, 0.8, 1))
    _, rays = _pixel_rays(pose, K)
    t_t = _ray_box(pose.position, rays, t_half, [20, 0, 10])
    t_o = _ray_box(pose.position, rays, o_half, [10, 0.6, 10])
    alone = np.isfinite(t_t).sum()
    visible = (np.isfinite(t_t) & (t_t < t_o)).sum()
    assert 0.2 < visible / alone < 0.8  # the scene really is a partial occlusion
    frame = cam.capture(pose)
    tgt = frame.box("target")
    assert abs(tgt.full_pixels - alone) <= 2 and abs(tgt.pixels - visible) <= 2
    assert tgt.visible_fraction == pytest.approx(visible / alone, abs=4 / alone)
    assert tgt.occluded and not tgt.truncated
    occ = frame.box("occluder")
    assert occ.visible_fraction == 1.0 and occ.occluded is False and occ.truncated is False


@pytest.mark.slow
def test_truncated_at_the_frame_edge_counts_pixels_beyond_it(world):
    cam = Camera(world)
    K = cam.intrinsics.K
    pose = CameraPose.look_at([0, 0, 10], [20, 0, 10])
    half, pos = [0.5, 1.5, 0.5], [12, 8.5, 10]  # straddles the left image edge
    _box(world, half, pos, owner="target")
    frame = cam.capture(pose)
    tgt = frame.box("target")
    # Oracle: ray-cast a virtual image three frames wide.
    _, rays = _pixel_rays(pose, K, u_range=(-W, 2 * W), v_range=(-H, 2 * H))
    full = np.isfinite(_ray_box(pose.position, rays, half, pos)).sum()
    _, rays_in = _pixel_rays(pose, K)
    inside = np.isfinite(_ray_box(pose.position, rays_in, half, pos)).sum()
    assert 0 < inside < full
    assert abs(tgt.full_pixels - full) <= 2 and abs(tgt.pixels - inside) <= 2
    assert tgt.truncated and not tgt.occluded and tgt.box[0] == -0.5
    assert tgt.visible_fraction == pytest.approx(inside / full, abs=4 / full)
    fast = cam.capture(pose, visibility=False).box("target")
    assert fast.truncated and fast.visible_fraction is None and fast.pixels == tgt.pixels


def test_capture_leaves_the_world_as_it_was(world):
    cam = Camera(world, CameraIntrinsics(width=320, height=240))
    b = _box(world, [0.5, 0.5, 0.5], [10, 0, 10], owner="a", rgba=(0.2, 0.7, 0.3, 0.85))
    _box(world, [0.5, 0.5, 0.5], [8, 0.6, 10], owner="b")
    before = [pb.getVisualShapeData(i, physicsClientId=world.client) for i in (0, 1)]
    state = pb.getBasePositionAndOrientation(b, physicsClientId=world.client)
    pose = CameraPose.look_at([0, 0, 10], [10, 0, 10])
    first = cam.capture(pose)
    again = cam.capture(pose, hidden=["b"])
    third = cam.capture(pose)
    assert [pb.getVisualShapeData(i, physicsClientId=world.client) for i in (0, 1)] == before
    assert pb.getBasePositionAndOrientation(b, physicsClientId=world.client) == state
    np.testing.assert_array_equal(first.rgb, third.rgb)
    assert first.box("a").occluded and again.box("b") is None
    assert again.box("a").pixels > first.box("a").pixels and not again.box("a").occluded
    rgb_only = cam.capture(pose, segmentation=False)
    assert rgb_only.segmentation is None and rgb_only.boxes == ()
    np.testing.assert_array_equal(rgb_only.rgb, first.rgb)
    assert first.rgb.shape == (240, 320, 3) and first.rgb.dtype == np.uint8
    assert first.depth.shape == (240, 320) and first.segmentation.dtype == np.int32


def test_hiding_the_ground_plane_by_body_id():
    with World() as world:  # with the ground plane
        _box(world, [0.5, 0.5, 0.5], [10, 0, 5], owner="a")
        cam = Camera(world, CameraIntrinsics(width=320, height=240))
        pose = CameraPose.look_at([0, 0, 10], [10, 0, 5])
        seen = cam.capture(pose, visibility=False)
        bare = cam.capture(pose, visibility=False, hidden=[world.plane_id])
        assert np.any(seen.segmentation == world.plane_id)
        assert not np.any(bare.segmentation == world.plane_id)
        assert bare.box("a").pixels == seen.box("a").pixels  # the ground never covered it
        assert np.isinf(bare.depth[bare.segmentation == -1]).all()
