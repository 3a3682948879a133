"""The record of one MSDU handed to the swarm network, shared by the network and its MACs."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from testbed.swarm.timing import SECOND


@dataclasses.dataclass(eq=False)
class Packet:
    """Record of one MSDU handed to the network (times in ns, ``None`` until they happen).

    ``status``: "queued" → "acked" (unicast confirmed), "sent" (broadcast on the air),
    "dropped_queue" (interface queue full), "dropped_retry" (retry limit reached).
    ``t_delivered_ns``: when the destination decoded it (unicast, first copy) or when the
    broadcast ended (``n_received`` nodes decoded it, ``n_collided`` locked onto it but lost it
    to interference, summed over all attempts for a unicast). Latency = delivered − enqueued; the
    per-hop MAC delay = done − head of line.
    """

    pid: int
    src: int
    dst: int
    size_bytes: int
    rate_mbps: int
    kind: str
    payload: Any
    t_enqueue_ns: int
    on_done: Callable[[Packet], None] | None = None
    status: str = "queued"
    seq: int = 0
    attempts: int = 0
    t_hol_ns: int | None = None
    t_first_tx_ns: int | None = None
    t_done_ns: int | None = None
    t_delivered_ns: int | None = None
    n_received: int = 0
    n_collided: int = 0

    @property
    def latency_s(self) -> float | None:
        """Enqueue → delivery (s), or None if never delivered."""
        if self.t_delivered_ns is None:
            return None
        return (self.t_delivered_ns - self.t_enqueue_ns) / SECOND

    @property
    def mac_delay_s(self) -> float | None:
        """Head of line → done (ACK received, broadcast sent or dropped) (s)."""
        if self.t_done_ns is None or self.t_hol_ns is None:
            return None
        return (self.t_done_ns - self.t_hol_ns) / SECOND
