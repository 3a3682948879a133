"""Beacon load: adaptive interval from heard neighbours, neighbour tables, reproducible runs."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.sensing.beacon import BeaconIntervalConfig
from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.beacons import BEACON_MSDU_BYTES, BeaconService
from testbed.swarm.mobility import RandomWaypoint, RandomWaypointConfig, StaticPositions
from testbed.swarm.network import Network


class _Opposite:
    """Two nodes 100 m apart flying in opposite directions at 10 m/s (relative speed 20 m/s)."""

    n = 2

    def positions(self, t: float) -> np.ndarray:
        return np.array([[0.0, 10.0 * t, 50.0], [100.0, -10.0 * t, 50.0]])

    def velocities(self, t: float) -> np.ndarray:
        return np.array([[0.0, 10.0, 0.0], [0.0, -10.0, 0.0]])


def test_interval_follows_the_relative_speed_of_heard_neighbours() -> None:
    # Before node 0 hears node 1 it beacons every T_max = 1 s; afterwards every
    # D / v_rel = 4 m / 20 m/s = 0.2 s (within [0.1, 1] s), exact to the nanosecond.
    net = Network(2, _Opposite(), LogDistanceChannel(shadowing_sigma_db=0.0),
                  np.random.default_rng(1))
    svc = BeaconService(net, np.random.default_rng(2))
    net.run(5.0)
    mine = [p for p in net.packets if p.src == 0]
    heard = min(p.t_delivered_ns for p in net.packets if p.src == 1)
    gaps = np.diff([p.t_enqueue_ns for p in mine])
    before = [g for p, g in zip(mine[1:], gaps, strict=True) if p.t_enqueue_ns <= heard + 10**9]
    after = [g for p, g in zip(mine[1:], gaps, strict=True) if p.t_enqueue_ns > heard + 10**9]
    assert before[0] == 1_000_000_000
    assert after and all(g == 200_000_000 for g in after)
    assert all(p.size_bytes == BEACON_MSDU_BYTES == 74 for p in net.packets)
    assert svc.heard_t[0, 1] > 0 and svc.heard_t[1, 0] > 0
    np.testing.assert_allclose(svc.heard_velocity[0, 1], [0.0, -10.0, 0.0])


def test_static_nodes_beacon_at_the_longest_interval_from_a_random_phase() -> None:
    pos = np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0], [0.0, 50.0, 0.0]])
    net = Network(3, StaticPositions(pos), LogDistanceChannel(), np.random.default_rng(3))
    BeaconService(net, np.random.default_rng(4), BeaconIntervalConfig())
    net.run(4.5)
    for node in range(3):
        t = np.array([p.t_enqueue_ns for p in net.packets if p.src == node])
        assert 0 <= t[0] < 1_000_000_000
        assert np.all(np.diff(t) == 1_000_000_000)


def _run(seed: int) -> list[tuple]:
    r_mob, r_net, r_bcn = np.random.default_rng(seed).spawn(3)
    mob = RandomWaypoint(60, RandomWaypointConfig(v_max=60.0), r_mob)
    net = Network(60, mob, LogDistanceChannel(), r_net)
    BeaconService(net, r_bcn)
    net.run(1.5)
    return [(p.src, p.t_enqueue_ns, p.t_first_tx_ns, p.t_done_ns, p.n_received)
            for p in net.packets]


def test_same_seed_same_run() -> None:
    a, b = _run(21), _run(21)
    assert a == b and len(a) > 100
    assert _run(22) != a


def test_beacon_latency_is_one_frame_time_on_a_light_load() -> None:
    n = 40
    # 40 UAVs (≤ 400 beacons/s of 172 µs ≈ 7 % load): most beacons go out at once, so the
    # median enqueue → delivery latency is the 6 Mbit/s airtime of a 110-byte MPDU, 172 µs
    # (20 + 4·ceil(902/24) µs), and the mean is well under a millisecond.
    r_mob, r_net, r_bcn = np.random.default_rng(5).spawn(3)
    net = Network(n, RandomWaypoint(n, RandomWaypointConfig(v_max=60.0), r_mob),
                  LogDistanceChannel(), r_net)
    BeaconService(net, r_bcn)
    net.run(3.0)
    lat = np.array([p.latency_s for p in net.packets if p.latency_s is not None])
    assert np.median(lat) == pytest.approx(172e-6, abs=1e-9)
    assert lat.mean() < 1e-3
