"""Saturated single-hop scenario: the simulation side of the Bianchi validation.

``n`` stations on a small circle (radius 5 m) around a sink, every station always has a frame
for the sink (a new MSDU is queued the moment the previous one is acked or dropped). With the
default channel every station hears every other one far above the carrier-sense thresholds, and
two overlapping frames at the sink have nearly equal power (SINR ≈ 0 dB), so there is no
capture: Bianchi's assumptions.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.mobility import StaticPositions
from testbed.swarm.network import Delivery, Network, NetworkConfig
from testbed.swarm.timing import SECOND


@dataclasses.dataclass(frozen=True)
class SaturationResult:
    """Measured throughput (bit/s of MSDU payload at the sink) and the counts behind it.

    ``batch_bps``: throughput of each of ``len(batch_bps)`` equal batches of the measuring
    window (for a batch-means error estimate). ``mean_service_s``: mean MAC service time
    (head of line → acked or dropped) of the frames completed in the window, ``completed``
    their number (acked + dropped), ``dropped`` those dropped at the retry limit.
    """

    n: int
    throughput_bps: float
    delivered: int
    data_frames: int
    acked: int
    events: int
    batch_bps: tuple[float, ...]
    mean_service_s: float
    completed: int
    dropped: int


def simulate_saturation(n: int, msdu_bytes: int, rate_mbps: int, duration_s: float,
                        warmup_s: float, seed: int, batches: int = 10,
                        channel: LogDistanceChannel | None = None) -> SaturationResult:
    """Run ``n`` saturated stations for ``warmup_s + duration_s`` s; measure after the warm-up."""
    angles = 2 * math.pi * np.arange(n) / n
    pos = np.zeros((n + 1, 3))
    pos[1:, 0] = 5.0 * np.cos(angles)
    pos[1:, 1] = 5.0 * np.sin(angles)
    net = Network(n + 1, StaticPositions(pos), channel or LogDistanceChannel(),
                  np.random.default_rng(seed), NetworkConfig(rate_mbps=rate_mbps),
                  keep_packets=False)
    t0 = round(warmup_s * SECOND)
    t_end = t0 + round(duration_s * SECOND)
    edges = np.linspace(t0, t_end, batches + 1)
    times: list[int] = []

    def on_rx(d: Delivery) -> None:
        if d.packet.dst == 0:
            times.append(d.t_ns)

    service: list[float] = []
    dropped = [0]

    def refill(pkt) -> None:
        if pkt.t_done_ns >= t0:
            service.append(pkt.mac_delay_s)
            dropped[0] += pkt.status == "dropped_retry"
        net.send(pkt.src, 0, msdu_bytes, on_done=refill)

    net.add_receiver(on_rx)
    for s in range(1, n + 1):
        net.send(s, 0, msdu_bytes, on_done=refill)
    net.run(t_end / SECOND)
    t = np.asarray(times)
    counts, _ = np.histogram(t, bins=edges)
    bits = 8 * msdu_bytes
    batch_s = duration_s / batches
    inside = int(counts.sum())
    return SaturationResult(n=n, throughput_bps=inside * bits / duration_s, delivered=inside,
                            data_frames=net.counters.data_frames, acked=net.counters.acked,
                            events=net.counters.events,
                            batch_bps=tuple(float(c) * bits / batch_s for c in counts),
                            mean_service_s=float(np.mean(service)), completed=len(service),
                            dropped=dropped[0])
