"""Camera rendering speed: ms per 640×480 TinyRenderer frame in the paper's two-vehicle scene.

Rows: our ``GimbalCamera.capture`` for RGB + depth only, with the segmentation mask and boxes,
and with the full ground truth (plus the visible-fraction renders); each against the bare
``pb.getCameraImage`` call with the same matrices and flags (the baseline, same process), so the
ratio is our overhead. A second scene without the ground plane shows what the plane costs.
"""

from __future__ import annotations

import pybullet as pb

from testbed.benchmarks.registry import BenchContext, BenchRow, median_time, register


def _scene(ground: bool):
    from testbed.sensing.gimbal import GimbalCamera, GimbalConfig
    from testbed.sim.trajectories import paper_trial
    from testbed.sim.vehicle import Vehicle
    from testbed.sim.world import World, WorldConfig

    world = World(WorldConfig(ground_plane=ground))
    for v in paper_trial(0).vehicles:
        Vehicle(world, v.airframe, v.name, v.position, v.yaw, v.trajectory)
    cam = GimbalCamera(world, "m300", gimbal=GimbalConfig(mode="look_at", target="zf_f1200"))
    return world, cam


def _rows(ground: bool, n: int) -> list[BenchRow]:
    from testbed.sensing.camera import gl_projection_matrix

    world, cam = _scene(ground)
    intr = cam.intrinsics
    view = cam.pose().view_matrix()
    proj = gl_projection_matrix(intr.K, intr.width, intr.height, intr.near, intr.far)
    scene = "with ground plane" if ground else "no ground plane"

    def raw(flags: int) -> None:
        pb.getCameraImage(intr.width, intr.height, view, proj, shadow=0,
                          renderer=pb.ER_TINY_RENDERER, flags=flags, physicsClientId=world.client)

    cases = [
        ("rgb", lambda: cam.capture(segmentation=False), pb.ER_NO_SEGMENTATION_MASK),
        ("rgb+seg+boxes", lambda: cam.capture(visibility=False), 0),
        ("rgb+seg+boxes+visibility", cam.capture, 0),
    ]
    rows = []
    for name, fn, flags in cases:
        base = median_time(lambda f=flags: raw(f), n) * 1e3
        value = median_time(fn, n) * 1e3
        rows.append(BenchRow(
            "render", f"{name} 640x480, {scene}", value, "ms/frame", baseline=base,
            ratio=value / base, note="baseline: bare pb.getCameraImage, same matrices and flags",
            extra={"repeats": n, "boxes": [b.name for b in cam.capture().boxes]},
        ))
    world.close()
    return rows


@register("render")
def camera_frame(ctx: BenchContext) -> list[BenchRow]:
    n = ctx.repeats(30)
    return _rows(True, n) + _rows(False, n)
