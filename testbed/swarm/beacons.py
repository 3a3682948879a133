"""Beacon load on the swarm network: every node broadcasts beacons at the adaptive interval.

The interval rule and the wire size are the beacon module's (:mod:`testbed.sensing.beacon`,
:mod:`testbed.trust.wire`): ``interval = clip(D / v_rel, T_min, T_max)`` with ``v_rel`` the
largest speed of a neighbour relative to the node, from the velocities in the beacons it heard
within ``neighbour_timeout_s``; the first beacon of each node at a uniform random phase in
``[0, T_max)``. Each beacon is a UDP/IPv4 broadcast (assumption: the D-ID is an IP address, so
beacons travel as IP datagrams): MSDU = 46-byte beacon + 8-byte UDP + 20-byte IPv4 header = 74
bytes, sent at the network's broadcast rate.

The beacon's content is a :class:`SwarmBeacon` with the sender's true position and velocity at
the moment it is queued (an EC layer that wants GNSS errors or the full wire record passes its
own ``payload_fn``). Neighbour tables are ``(n, n)`` arrays updated once per delivered beacon
for all its receivers at once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from testbed.sensing.beacon import BeaconIntervalConfig, beacon_interval
from testbed.swarm.beacon_kernels import max_relative_speed_sq
from testbed.swarm.network import BROADCAST, Delivery, Network
from testbed.swarm.timing import SECOND
from testbed.trust.wire import PACKET_SIZE

UDP_IPV4_HEADER_BYTES = 28  # RFC 768 (8) + RFC 791 minimum header (20)
BEACON_MSDU_BYTES = PACKET_SIZE + UDP_IPV4_HEADER_BYTES


@dataclasses.dataclass(frozen=True, slots=True)
class SwarmBeacon:
    """Beacon content: sender ``node``, sequence ``seq``, queue time ``t_s`` (s), true
    ``position`` (m, shape (3,)) and ``velocity`` (m/s, shape (3,)) at that time."""

    node: int
    seq: int
    t_s: float
    position: np.ndarray
    velocity: np.ndarray


class BeaconService:
    """Schedules every node's beacons on ``net`` and keeps each node's neighbour table.

    ``payload_fn(node, seq, t_s, position, velocity)`` builds a beacon's payload (default
    :class:`SwarmBeacon`); the payload must expose ``velocity`` for the adaptive interval; a
    payload of None skips this beacon (the next one is scheduled as usual).
    ``heard_t[i, j]``: time (s) node i last decoded a beacon of node j (−inf: never);
    ``heard_velocity[i, j]``: the velocity (m/s) in it; ``heard_rssi[i, j]``: its RSSI (dBm).
    """

    def __init__(self, net: Network, rng: np.random.Generator,
                 config: BeaconIntervalConfig | None = None,
                 size_bytes: int = BEACON_MSDU_BYTES,
                 payload_fn: Callable[..., Any] | None = None):
        self.net = net
        self.cfg = config or BeaconIntervalConfig()
        self.size_bytes = size_bytes
        self.payload_fn = payload_fn or SwarmBeacon
        n = net.n
        self.heard_t = np.full((n, n), -np.inf)
        self.heard_velocity = np.zeros((n, n, 3))
        self.heard_rssi = np.full((n, n), np.nan)
        self.seq = np.zeros(n, dtype=np.int64)
        self.sent = 0
        net.add_receiver(self._on_delivery)
        phases = rng.uniform(0.0, self.cfg.max_interval_s, n)
        for i in range(n):
            net.call_at(round(phases[i] * SECOND), self._beacon, i)

    def relative_speed(self, node: int, t_s: float, own_velocity: np.ndarray) -> float:
        """Largest neighbour speed (m/s) relative to ``node`` over beacons heard recently."""
        found, sq = max_relative_speed_sq(self.heard_t[node], self.heard_velocity[node],
                                          t_s - self.cfg.neighbour_timeout_s,
                                          np.asarray(own_velocity, float))
        return float(np.sqrt(sq)) if found else 0.0

    def _beacon(self, now: int, node: int) -> None:
        t = now / SECOND
        pos = self.net.mobility.positions(t)[node].copy()
        vel = self.net.mobility.velocities(t)[node].copy()
        seq = int(self.seq[node])
        self.seq[node] = (seq + 1) % 2**32
        payload = self.payload_fn(node, seq, t, pos, vel)
        if payload is not None:  # None: the payload function has nothing to send (no fix)
            self.net.send(node, BROADCAST, self.size_bytes, payload=payload, kind="beacon")
            self.sent += 1
        interval = beacon_interval(self.cfg, self.relative_speed(node, t, vel))
        self.net.call_at(now + round(interval * SECOND), self._beacon, node)

    def _on_delivery(self, d: Delivery) -> None:
        if d.packet.kind != "beacon":
            return
        src = d.packet.src
        self.heard_t[d.receivers, src] = d.t_s
        self.heard_velocity[d.receivers, src] = d.packet.payload.velocity
        self.heard_rssi[d.receivers, src] = d.rssi_dbm
