"""Swarm network benchmarks: wall time per simulated second with beacon load, events per second,
and the Bianchi validation table (saturation throughput, simulated vs analytical)."""

from __future__ import annotations

import time

import numpy as np

from testbed.benchmarks.registry import BenchContext, BenchRow, register
from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.beacons import BeaconService
from testbed.swarm.bianchi import saturation_throughput
from testbed.swarm.mobility import RandomWaypoint, RandomWaypointConfig
from testbed.swarm.network import Network
from testbed.swarm.saturation import simulate_saturation


def _beacon_run(n: int, sim_s: float, v_max: float, seed: int) -> tuple[float, Network]:
    r_mob, r_net, r_bcn = np.random.default_rng(seed).spawn(3)
    mob = RandomWaypoint(n, RandomWaypointConfig(v_max=v_max), r_mob)
    net = Network(n, mob, LogDistanceChannel(), r_net, keep_packets=False)
    BeaconService(net, r_bcn)
    t0 = time.perf_counter()
    net.run(sim_s)
    return time.perf_counter() - t0, net


@register("swarm")
def beacon_load(ctx: BenchContext) -> list[BenchRow]:
    """40 and 140 UAVs, random waypoint 5–60 m/s, adaptive beacons only, 10 simulated s."""
    rows = []
    sim_s = 2.0 if ctx.quick else 10.0
    repeats = 1 if ctx.quick else 3
    for n in (40, 140):
        runs = [_beacon_run(n, sim_s, 60.0, ctx.seed + k) for k in range(repeats)]
        walls = sorted(w for w, _ in runs)
        wall = walls[len(walls) // 2]
        net = runs[0][1]
        ev = net.counters.events
        rows.append(BenchRow("swarm", f"beacons_{n}uav_wall_per_sim_s", wall / sim_s, "s/s",
                             note=f"median of {repeats}, {sim_s:g} s simulated, v_max 60",
                             extra={"frames": net.counters.data_frames, "events": ev}))
        rows.append(BenchRow("swarm", f"beacons_{n}uav_events_per_s",
                             ev / runs[0][0], "events/s",
                             extra={"frames_per_sim_s": net.counters.data_frames / sim_s}))
    return rows


@register("swarm")
def bianchi_table(ctx: BenchContext) -> list[BenchRow]:
    """Saturation throughput of 5–50 stations (1500 B at 54 Mbit/s) vs Bianchi's model."""
    rows = []
    sim_s = 0.5 if ctx.quick else 5.0
    for n in (5, 10, 20, 50):
        model = saturation_throughput(n, 1500, 54)
        sim = simulate_saturation(n, 1500, 54, duration_s=sim_s, warmup_s=0.1, seed=ctx.seed)
        b = np.asarray(sim.batch_bps)
        se = float(b.std(ddof=1) / np.sqrt(b.size))
        rows.append(BenchRow("swarm", f"bianchi_{n}_stations", sim.throughput_bps / 1e6,
                             "Mbit/s", baseline=model.throughput_bps / 1e6,
                             ratio=sim.throughput_bps / model.throughput_bps,
                             note=f"sim/model, {sim_s:g} s, "
                                  f"s.e. {100 * se / sim.throughput_bps:.2f} %",
                             extra={"p_model": model.p, "tau_model": model.tau}))
    return rows
