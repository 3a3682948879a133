"""Sensor and radio model speed: beacon codec, radar scan with occlusion, a sensor-suite epoch.

Baselines timed in the same process: the radar's batched occlusion test (one ``rayTestBatch``)
against one ``rayTest`` call per target, and the vectorised channel draw against a Python loop
over receivers.
"""

from __future__ import annotations

import math

import numpy as np

from testbed.benchmarks.registry import BenchContext, BenchRow, median_time, register


def _ring(n: int, radius: float, z: float) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.full(n, z)])


@register("sensors")
def beacon_codec(ctx: BenchContext) -> list[BenchRow]:
    """Encode + decode one 46-byte beacon (µs per packet)."""
    from testbed.trust.wire import Beacon, decode, encode

    b = Beacon("10.0.0.7", 42, 12.345678, 40.0001234, 116.3509876, 65.432, 3.21, 4.7, -1.25,
               "hexacopter", (20, 20, 20))
    n = 2000
    t = median_time(lambda: [decode(encode(b)) for _ in range(n)], ctx.repeats(20))
    return [BenchRow("sensors", "beacon_encode_decode", t / n * 1e6, "µs/packet",
                     note="encode + CRC-32 + decode", extra={"packets_per_call": n})]


@register("sensors")
def radar_occlusion(ctx: BenchContext) -> list[BenchRow]:
    """One radar scan over 40 targets with PyBullet occlusion: batched rays vs per-target rays."""
    import pybullet as pb

    from testbed.sensing.radar import CsmRadar, RadarConfig, RadarTarget
    from testbed.sim.world import World, WorldConfig

    with World(WorldConfig(ground_plane=False), seed=ctx.seed) as w:
        pos = _ring(40, 20.0, 15.0)
        col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.5, physicsClientId=w.client)
        bodies = [pb.createMultiBody(0.0, col, basePosition=list(p), physicsClientId=w.client)
                  for p in pos]
        obs = pb.createMultiBody(0.0, col, basePosition=[0, 0, 15], physicsClientId=w.client)
        targets = [RadarTarget(f"u{i}", p, np.zeros(3), b)
                   for i, (p, b) in enumerate(zip(pos, bodies, strict=True))]
        radar = CsmRadar(RadarConfig(), "obs", np.random.default_rng(ctx.seed))
        o = np.array([0.0, 0.0, 15.0])
        reps = ctx.repeats(50)
        t_scan = median_time(lambda: radar.scan(0.0, o, np.zeros(3), targets, w.client, obs),
                             reps)

        def per_ray() -> None:
            for p in pos:
                pb.rayTest(o.tolist(), p.tolist(), physicsClientId=w.client)

        def batched() -> None:
            pb.rayTestBatch([o.tolist()] * len(pos), pos.tolist(), physicsClientId=w.client)

        t_batch = median_time(batched, reps)
        t_loop = median_time(per_ray, reps)
    return [
        BenchRow("sensors", "radar_scan_40_targets", t_scan * 1e3, "ms/scan",
                 note="FOV, occlusion, Pd, noise, clutter"),
        BenchRow("sensors", "occlusion_rays_40", t_batch * 1e6, "µs", baseline=t_loop * 1e6,
                 ratio=t_batch / t_loop, note="rayTestBatch vs 40 × rayTest"),
    ]


@register("sensors")
def channel_draws(ctx: BenchContext) -> list[BenchRow]:
    """Channel draw for 140 receivers (the paper's largest swarm): vectorised vs Python loop."""
    from testbed.sensing.radio import LogDistanceChannel

    ch = LogDistanceChannel()
    rng = np.random.default_rng(ctx.seed)
    d = rng.uniform(1, 600, 140)
    reps = ctx.repeats(200)
    t_vec = median_time(lambda: ch.transmit(d, rng), reps)
    t_loop = median_time(lambda: [ch.transmit(float(x), rng) for x in d], reps)
    return [BenchRow("sensors", "channel_transmit_140", t_vec * 1e6, "µs", baseline=t_loop * 1e6,
                     ratio=t_vec / t_loop, note="vectorised vs per-receiver loop")]


@register("sensors")
def suite_epoch(ctx: BenchContext) -> list[BenchRow]:
    """One SensorSuite.observe: the paper pair in a PyBullet world, and 40 vehicles (no world)."""
    from testbed.sensing.suite import SensorSuite, VehicleSensors, vehicle_sensors
    from testbed.sim.state import VehicleState
    from testbed.sim.vehicle import Vehicle
    from testbed.sim.world import World

    rows = []
    with World(seed=ctx.seed) as w:
        m = Vehicle(w, "m300", "m300", (0.0, 0.0, 15.0))
        z = Vehicle(w, "zf_f1200", "zf1200", (-8.0, 0.0, 14.0))
        suite = SensorSuite([vehicle_sensors(m, "10.0.0.1", rtk=True, radar=True,
                                             lrf_target="zf1200"),
                             vehicle_sensors(z, "10.0.0.2")], seed=ctx.seed, world=w)
        states = [m.state(), z.state()]
        clock = iter(range(10**9))
        t = median_time(lambda: suite.observe(next(clock) * 0.1, states), ctx.repeats(100))
    rows.append(BenchRow("sensors", "suite_epoch_paper_pair", t * 1e3, "ms/epoch",
                         note="GNSS, beacons, radar (occlusion) and LRF at 10 Hz"))
    n = 40
    pos = _ring(n, 100.0, 50.0)
    specs = [VehicleSensors(f"u{i}", f"10.0.{i // 250}.{i % 250 + 1}", "quadrotor", (0, 0, 0),
                            radar=True) for i in range(n)]
    suite = SensorSuite(specs, seed=ctx.seed)
    clock2 = iter(range(10**9))

    def epoch() -> None:
        t = next(clock2) * 0.1
        suite.observe(t, [VehicleState(s.name, t, p, np.zeros(3), np.array([0, 0, 0, 1.0]),
                                       np.zeros(3)) for s, p in zip(specs, pos, strict=True)])

    t = median_time(epoch, ctx.repeats(30))
    rows.append(BenchRow("sensors", "suite_epoch_40_vehicles", t * 1e3, "ms/epoch",
                         note="40 radars, 40 GNSS, beacons at 1 Hz each; no occlusion"))
    return rows
