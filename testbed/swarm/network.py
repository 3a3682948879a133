"""The swarm network: nodes with 802.11 DCF MACs on one shared channel, run on SimPy.

Wiring: a :class:`Network` owns the event clock (:class:`~testbed.swarm.events.EventQueue`,
integer ns), one
:class:`~testbed.swarm.phy.Medium` (vectorised PHY state of all nodes), one
:class:`~testbed.swarm.mac.DcfMac` per node and the packet records. Upper layers (beacons, the
EC methods) talk to it through three calls:

- ``net.send(src, dst, size_bytes, payload=..., kind=..., on_done=...)`` queues an MSDU at node
  ``src`` for node ``dst`` or :data:`BROADCAST` and returns its :class:`Packet` record;
- ``net.add_receiver(fn)`` registers ``fn(delivery: Delivery)``, called once per frame that
  reached the upper layer of one or more nodes (a broadcast: every decoding node at once, as
  arrays; a unicast: its destination, duplicates removed);
- ``net.call_at(t_ns, fn, *args)`` / ``net.call_in(delay_s, fn, *args)`` schedule ``fn(now_ns,
  *args)``; ``net.run(until_s)`` advances the simulation.

``net.add_frame_observer(fn)`` is a PHY trace: ``fn(frame, outcome)`` for every frame (data and
ACK) when it leaves the air, with who decoded it and who lost it to interference.

Node positions come from a mobility object with ``positions(t_s) -> (n, 3)`` (m), queried at
every transmission start. Every random draw comes from the generator handed in: the same seed
gives the same run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.errors import NetworkError
from testbed.swarm.events import EventQueue
from testbed.swarm.mac import CarrierSense, DcfMac
from testbed.swarm.mac_kernels import NCOL
from testbed.swarm.packet import Packet
from testbed.swarm.phy import ACK, BROADCAST, DATA, Frame, Medium, PhyConfig, RxOutcome
from testbed.swarm.timing import SECOND, Dot11aTiming, ack_rate, check_rate

__all__ = ["BROADCAST", "Delivery", "Network", "NetworkConfig", "Packet"]


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Network parameters (sources in :mod:`timing`, :mod:`phy`).

    - ``rate_mbps`` = 6: default data rate, the lowest mandatory 802.11a rate, used for
      broadcasts (IEEE 802.11-2016 sends group-addressed frames at a basic rate) and, unless a
      send asks otherwise, for unicasts (assumption: no rate adaptation).
    - ``queue_limit`` = 50 frames: drop-tail interface queue length, the classic value of the
      CMU Monarch/ns-2 wireless node (``Queue/DropTail/PriQueue`` with ``ifqlen`` 50) used by
      MANET studies; assumption.
    """

    timing: Dot11aTiming = dataclasses.field(default_factory=Dot11aTiming)
    phy: PhyConfig = dataclasses.field(default_factory=PhyConfig)
    rate_mbps: int = 6
    queue_limit: int = 50

    def __post_init__(self) -> None:
        check_rate(self.rate_mbps)
        if isinstance(self.queue_limit, bool) or not isinstance(self.queue_limit, int) or \
                self.queue_limit < 0:
            raise NetworkError(f"network.queue_limit must be an integer >= 0, got "
                               f"{self.queue_limit!r}")


@dataclasses.dataclass
class Delivery:
    """One frame reaching the upper layer: ``receivers`` (int array of node indices) decoded
    ``packet`` at ``t_ns`` with received powers ``rssi_dbm`` (dBm, same order)."""

    packet: Packet
    receivers: np.ndarray
    rssi_dbm: np.ndarray
    t_ns: int

    @property
    def t_s(self) -> float:
        return self.t_ns / SECOND


@dataclasses.dataclass
class NetworkCounters:
    """Run totals: packets by fate, frames on the air and events processed."""

    enqueued: int = 0
    dropped_queue: int = 0
    dropped_retry: int = 0
    acked: int = 0
    broadcast_sent: int = 0
    data_frames: int = 0
    ack_frames: int = 0
    events: int = 0


class Network:
    """``n`` nodes moving by ``mobility`` on ``channel`` (see the module docstring)."""

    def __init__(self, n: int, mobility: Any, channel: LogDistanceChannel,
                 rng: np.random.Generator, config: NetworkConfig | None = None,
                 keep_packets: bool = True):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise NetworkError(f"network: number of nodes must be an integer >= 1, got {n!r}")
        if getattr(mobility, "n", n) != n:
            raise NetworkError(f"network: mobility has {mobility.n} nodes, network has {n}")
        self.n = int(n)
        self.config = config or NetworkConfig()
        self.clock = EventQueue()
        self.mobility = mobility
        self.channel = channel
        self.counters = NetworkCounters()
        self.packets: list[Packet] = []
        self._keep = keep_packets
        self._receivers: list[Callable[[Delivery], None]] = []
        self._observers: list[Callable[[Frame, RxOutcome], None]] = []
        self._next_pid = 0
        self._next_fid = 0
        phy_rng, mac_rng = rng.spawn(2)
        self.medium = Medium(self.n, channel, mobility.positions, phy_rng, self.config.phy,
                             self.call_at)
        t = self.config.timing
        self.mac_table = np.zeros((self.n, NCOL), np.int64)
        self.macs = [DcfMac(i, self, t, self.config.queue_limit, r)
                     for i, r in enumerate(mac_rng.spawn(self.n))]
        self.medium.listeners = self.macs
        self.medium.sense = CarrierSense(self.medium, self.macs, self.mac_table, self.clock, t)

    # -- clock and events --------------------------------------------------------------------------
    @property
    def now_ns(self) -> int:
        return self.clock.now

    @property
    def now_s(self) -> float:
        return self.clock.now / SECOND

    def call_at(self, t_ns: int, fn: Callable, *args: Any) -> None:
        """Run ``fn(now_ns, *args)`` at absolute time ``t_ns`` (ns, ≥ now)."""
        t_ns = int(t_ns)
        if t_ns < self.clock.now:
            raise NetworkError(f"call_at: time {t_ns} ns is in the past (now {self.clock.now} ns)")
        self.clock.push(t_ns, fn, args)

    def call_in(self, delay_s: float, fn: Callable, *args: Any) -> None:
        """Run ``fn(now_ns, *args)`` after ``delay_s`` seconds (rounded to the ns)."""
        if not delay_s >= 0:
            raise NetworkError(f"call_in: delay must be >= 0 s, got {delay_s}")
        self.call_at(self.clock.now + round(delay_s * SECOND), fn, *args)

    def run(self, until_s: float) -> None:
        """Advance the simulation to ``until_s`` seconds (events at exactly ``until_s`` are
        left for a later call)."""
        until = round(until_s * SECOND)
        if until < self.clock.now:
            raise NetworkError(f"run: until {until_s} s is before now ({self.now_s} s)")
        try:
            self.clock.run(until)
        finally:
            self.counters.events = self.clock.events

    # -- upper layer -------------------------------------------------------------------------------
    def add_receiver(self, fn: Callable[[Delivery], None]) -> None:
        """Register ``fn(delivery)`` for every frame delivered to an upper layer."""
        self._receivers.append(fn)

    def add_frame_observer(self, fn: Callable[[Frame, RxOutcome], None]) -> None:
        """Register ``fn(frame, outcome)``, called for every frame as it leaves the air."""
        self._observers.append(fn)

    def send(self, src: int, dst: int, size_bytes: int, payload: Any = None, kind: str = "data",
             rate_mbps: int | None = None,
             on_done: Callable[[Packet], None] | None = None) -> Packet:
        """Queue an MSDU of ``size_bytes`` bytes at node ``src`` for ``dst`` (or BROADCAST).

        ``rate_mbps`` defaults to the config's rate. ``on_done(packet)`` runs when the packet is
        acked, sent (broadcast) or dropped. Returns the packet record (status "dropped_queue"
        at once if the interface queue is full).
        """
        if not 0 <= src < self.n:
            raise NetworkError(f"send: src {src!r} is not a node index in [0, {self.n})")
        if dst != BROADCAST and not (0 <= dst < self.n and dst != src):
            raise NetworkError(f"send: dst {dst!r} must be BROADCAST or another node index")
        if isinstance(size_bytes, bool) or int(size_bytes) != size_bytes or size_bytes < 1 \
                or size_bytes > 2304:
            raise NetworkError(f"send: size_bytes must be an integer in [1, 2304] (802.11 "
                               f"maximum MSDU), got {size_bytes!r}")
        rate = check_rate(self.config.rate_mbps if rate_mbps is None else rate_mbps)
        now = self.now_ns
        pkt = Packet(pid=self._next_pid, src=src, dst=dst, size_bytes=int(size_bytes),
                     rate_mbps=rate, kind=kind, payload=payload, t_enqueue_ns=now,
                     on_done=on_done)
        self._next_pid += 1
        self.counters.enqueued += 1
        if self._keep:
            self.packets.append(pkt)
        if not self.macs[src].enqueue(pkt, now):
            self.packet_done(pkt, "dropped_queue", now)
        return pkt

    # -- called by the MACs ------------------------------------------------------------------------
    def transmit(self, frame: Frame, now: int) -> None:
        """Put a MAC's frame on the air and schedule its end."""
        frame.fid = self._next_fid
        frame.t_start_ns = now
        self._next_fid += 1
        if frame.kind == DATA:
            self.counters.data_frames += 1
        else:
            self.counters.ack_frames += 1
        self.medium.start(frame, now)
        self.call_at(now + frame.duration_ns, self._end_frame, frame)

    def _end_frame(self, now: int, frame: Frame) -> None:
        out = self.medium.end(frame, now)
        for fn in self._observers:
            fn(frame, out)
        macs = self.macs
        for i in out.failed.tolist():
            macs[i].on_rx_failed(now)
        macs[frame.src].on_tx_end(frame, now)
        if frame.kind == ACK:
            if frame.dst in out.ok:
                macs[frame.dst].on_ack(frame, now)
            return
        pkt = frame.packet
        pkt.n_collided += int(out.failed.size)
        if frame.dst == BROADCAST:
            pkt.t_delivered_ns = now
            pkt.n_received = int(out.ok.size)
            if out.ok.size:
                self._deliver(Delivery(pkt, out.ok, out.rssi_dbm, now))
            return
        hit = np.flatnonzero(out.ok == frame.dst)
        others = out.ok[out.ok != frame.dst]
        t = self.config.timing
        self.medium.set_nav(others, now + t.sifs_ns + t.ack_airtime_ns(
            ack_rate(frame.rate_mbps)), now)
        if hit.size and macs[frame.dst].on_data_rx(frame, now):
            if pkt.t_delivered_ns is None:
                pkt.t_delivered_ns = now
            pkt.n_received = 1
            self._deliver(Delivery(pkt, out.ok[hit], out.rssi_dbm[hit], now))

    def _deliver(self, delivery: Delivery) -> None:
        for fn in self._receivers:
            fn(delivery)

    def packet_done(self, pkt: Packet, status: str, now: int) -> None:
        """Record a packet's fate and run its ``on_done``."""
        pkt.status = status
        pkt.t_done_ns = now
        c = self.counters
        if status == "acked":
            c.acked += 1
        elif status == "sent":
            c.broadcast_sent += 1
        elif status == "dropped_queue":
            c.dropped_queue += 1
        elif status == "dropped_retry":
            c.dropped_retry += 1
        if pkt.on_done is not None:
            pkt.on_done(pkt)

