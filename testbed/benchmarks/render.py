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


# The replay camera's frame (render + composite + truth boxes), one target in view, timed in a
# subprocess so that an older revision's renderer can run beside today's.
RENDER_BASELINE_REVISION = "e815131"  # the last renderer before the world-laid-out scenery
_REPLAY_FRAME_CHILD = """
import json, sys, time
import numpy as np
from testbed.sensing.camera import CameraIntrinsics, CameraPose
from testbed.sensing.replay_camera import ReplayCamera
from testbed.sim.airframe import load_airframe
from testbed.sim.state import VehicleState
n = int(sys.argv[1])
intr = CameraIntrinsics()
cam = ReplayCamera({"zf_f1200": load_airframe("zf_f1200")}, intr.K, intr.width, intr.height, 0)
q = np.array([0.0, 0.0, 0.0, 1.0])
times = []
for i in range(n + 3):
    target = np.array([30.0 * np.cos(0.02 * i), 30.0 * np.sin(0.02 * i), 12.0 + 0.1 * i])
    pose = CameraPose.look_at([0.0, 0.0, 10.0], target)
    st = {"zf_f1200": VehicleState("zf_f1200", 0.0, target, np.zeros(3), q, np.zeros(3))}
    t0 = time.perf_counter()
    cam.capture(0.0, pose, st)
    times.append(time.perf_counter() - t0)
cam.close()
print(json.dumps({"ms": float(np.median(times[3:]) * 1e3)}))
"""


@register("render")
def replay_frame_vs_baseline(ctx: BenchContext) -> list[BenchRow]:
    """ms per replay-camera frame (640×480, one hexacopter 30 m away, the camera panning) by
    today's renderer and by the renderer of :data:`RENDER_BASELINE_REVISION`, each in its own
    subprocess in this bench run; the ratio today / baseline."""
    from testbed.benchmarks.baseline_tree import BaselineUnavailable, compare_trees

    n = 10 if ctx.quick else 60
    try:
        r = compare_trees(_REPLAY_FRAME_CHILD, [str(n)], RENDER_BASELINE_REVISION, 1800.0,
                          "render baseline")
    except BaselineUnavailable as e:
        return [BenchRow("render", "replay_frame_vs_baseline", float("nan"), "ms/frame",
                         note=str(e))]
    cur, base = r["current"]["ms"], r["baseline"]["ms"]
    return [BenchRow("render", "replay_frame_vs_baseline", cur, "ms/frame", baseline=base,
                     ratio=cur / base, note=f"baseline {r['revision'][:7]}, median of {n} "
                     "frames, one target in view", extra={"frames": n})]
