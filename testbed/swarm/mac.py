"""IEEE 802.11 DCF (basic access) of one node, driven by events rather than slot ticks.

Behaviour (IEEE Std 802.11-2016 §10.3; choices where the standard leaves room follow ns-3's
``ChannelAccessManager``/``Txop``):

- **Access**: a frame reaching an idle MAC (no backoff pending) while the medium is idle is sent
  as soon as the medium has been idle for DIFS (EIFS after an erroneous reception) — at once if
  it already has been, so an uncontended frame sees no backoff. If the medium is busy on arrival,
  or turns busy during that DIFS, the backoff procedure runs.
- **Backoff**: the counter is drawn uniformly from ``[0, CW]``; it counts down one per idle slot
  after the medium has been idle for DIFS/EIFS, and freezes while the medium is busy. Instead of
  one event per slot, the MAC schedules a single event at the slot boundary where the counter
  would reach zero, ``S + k·slot`` (S: end of the DIFS/EIFS), and on a busy medium at time t
  subtracts the whole slots elapsed, ``⌊(t − S)/slot⌋``, and cancels the event. A busy
  indication at exactly the expiry boundary does not stop the transmission (two stations whose
  counters reach zero in the same slot collide, as in the standard and Bianchi's model).
- **Post-backoff**: a backoff is drawn after every transmission (success, drop or broadcast),
  even with an empty queue.
- **Unicast**: the receiver answers a decoded data frame with an ACK after SIFS, at the basic rate
  (highest of 6/12/24 Mbit/s not above the data rate), without sensing. The sender waits
  ACKTimeout (50 µs) for the ACK to begin; a missing or corrupted ACK counts a failure: CW
  doubles (CW ← min(2·CW + 1, CWmax)) and the frame is retried until ``short_retry_limit``
  transmissions have failed, then dropped. CW resets to CWmin after a success or a drop. After an
  ACK timeout the countdown resumes no earlier than DIFS after the timeout (ns-3's rule).
  Duplicates (a retry whose ACK was lost) are acknowledged but not delivered twice.
- **Broadcast**: sent once, no ACK, no retry, CW stays CWmin.
- **Queue**: a drop-tail FIFO of ``queue_limit`` frames waiting behind the one in service.

Times are integer ns.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Protocol

import numpy as np

from testbed.swarm.events import EventQueue
from testbed.swarm.packet import Packet
from testbed.swarm.phy import ACK, BROADCAST, DATA, Frame, Medium
from testbed.swarm.timing import Dot11aTiming, ack_rate


class MacHost(Protocol):
    """What a MAC needs of the network it serves (:class:`testbed.swarm.network.Network`):
    ``clock`` takes the backoff expiries directly, as deferred events (the MAC's hottest
    path, always in the future, so ``call_at``'s checks are skipped)."""

    medium: Medium
    clock: EventQueue

    def call_at(self, t_ns: int, fn: Callable, *args) -> None: ...

    def transmit(self, frame: Frame, now: int) -> None: ...

    def packet_done(self, pkt: Packet, status: str, now: int) -> None: ...

IDLE, CONTEND, TX, WAIT_ACK = range(4)


class DcfMac:
    """DCF state machine of node ``node`` in network ``net`` (see the module docstring)."""

    def __init__(self, node: int, net: MacHost, timing: Dot11aTiming, queue_limit: int,
                 rng: np.random.Generator):
        self.node = node
        self.net = net
        self.medium = net.medium
        self.t = timing
        self.queue_limit = queue_limit
        self.rng = rng
        self.queue: deque[Packet] = deque()
        self.cur: Packet | None = None
        self.state = IDLE
        self.cw = timing.cw_min
        self.failures = 0
        self.bo = 0  # remaining backoff slots
        self.immediate = False  # deferring DIFS without a backoff (access on an idle medium)
        self.count_start: int | None = None  # S: the countdown's start (ns)
        self.expiry: int | None = None  # E = S + bo·slot (ns)
        self.token = 0  # bumped by every change that makes a scheduled callback stale
        self.ack_timeout_end = -(10**18)
        self.awaiting_ack_frame = False
        self.seq = 0
        self.last_seq: dict[int, int] = {}
        self._clock = net.clock
        self._expiry_fn = self._on_expiry  # bound once: one expiry per idle turn of the medium
        self._slot_ns, self._difs_ns, self._eifs_ns = timing.slot_ns, timing.difs_ns, timing.eifs_ns
        # the backoff expiry as a deferred event (testbed.swarm.events): the live one's
        # (t, seq) and the one this MAC has on the heap; a live expiry later than that entry
        # waits off the heap until the entry pops, so a countdown frozen and resumed by many
        # busy periods puts one event on the heap instead of one per idle period
        self._live: tuple[int, int] | None = None
        self._on_heap: tuple[int, int] | None = None

    # -- upper side --------------------------------------------------------------------------------
    def enqueue(self, pkt: Packet, now: int) -> bool:
        """Queue ``pkt``; False (and the packet dropped) when the interface queue is full."""
        if self.cur is not None and len(self.queue) >= self.queue_limit:
            return False
        self.queue.append(pkt)
        if self.cur is None:
            self._load_next(now)
            if self.state == IDLE:
                self._access_idle_mac(now)
        return True

    def _load_next(self, now: int) -> None:
        if self.cur is None and self.queue:
            self.cur = self.queue.popleft()
            self.cur.t_hol_ns = now
            self.failures = 0
            self.seq += 1
            self.cur.seq = self.seq

    def _access_idle_mac(self, now: int) -> None:
        m = self.medium
        if m.busy[self.node]:
            self._draw()
            self._contend(now)
            return
        start = self._count_start(now)
        if start <= now:
            self._transmit(now)
        else:
            self.bo = 0
            self.immediate = True
            self._contend(now)

    # -- backoff -----------------------------------------------------------------------------------
    def _bump(self) -> None:
        """Make every scheduled callback stale: the token for the ACK timeout, and the live
        backoff expiry dropped (counted as the stale event it would have been if it never
        reached the heap)."""
        self.token += 1
        live = self._live
        if live is not None:
            self._live = None
            if live != self._on_heap:
                self._clock.count_unrun(live[0])

    def _draw(self) -> None:
        self.bo = int(self.rng.integers(0, self.cw + 1))
        self.immediate = False

    def _count_start(self, now: int) -> int:
        i, m = self.node, self.medium
        ifs = self._eifs_ns if m.rx_error[i] else self._difs_ns
        s = int(m.idle_since[i]) + ifs
        a = self.ack_timeout_end + self._difs_ns
        if a > s:
            s = a
        return s if s > now else now

    def _contend(self, now: int) -> None:
        self.state = CONTEND
        self.medium.watch[self.node] = True
        self.count_start = self.expiry = None
        self._bump()
        if not self.medium.busy[self.node]:
            self._schedule_expiry(now)

    def _schedule_expiry(self, now: int) -> None:
        self._bump()
        s = self._count_start(now)
        self.count_start = s
        self.expiry = e = s + self.bo * self._slot_ns
        key = (e, self._clock.take_seq())  # e >= s >= now: no past check needed
        self._live = key
        if self._on_heap is None or key < self._on_heap:
            self._clock.push_keyed(e, key[1], self._expiry_fn, (key[1],))
            self._on_heap = key

    def on_idle(self, now: int) -> None:
        """The medium at this node turned idle at ``now``: resume the countdown."""
        if self.state == CONTEND:
            self._schedule_expiry(now)

    def on_busy(self, now: int) -> None:
        """The medium at this node turned busy at ``now``: freeze the countdown."""
        if self.state != CONTEND or self.expiry is None:
            return
        if now >= self.expiry:
            return  # counter reaches zero in this very slot: transmit (collision if others do)
        if now > self.count_start:
            self.bo -= (now - self.count_start) // self._slot_ns
        self._bump()
        self.count_start = self.expiry = None
        if self.immediate:
            self._draw()

    def _on_expiry(self, now: int, seq: int) -> None:
        live = self._live
        if self._on_heap is not None and self._on_heap[1] == seq:
            self._on_heap = None
            if live is not None and live[1] != seq:  # the live expiry waited for this entry
                self._clock.push_keyed(live[0], live[1], self._expiry_fn, (live[1],))
                self._on_heap = live
        if live is None or live[1] != seq or self.state != CONTEND:
            return  # stale: the countdown was frozen or the MAC moved on since
        self._live = None
        self.bo = 0
        self.immediate = False
        self.count_start = self.expiry = None
        if self.cur is not None:
            self._transmit(now)
        else:
            self.state = IDLE
            self.medium.watch[self.node] = False

    # -- transmission ------------------------------------------------------------------------------
    def _transmit(self, now: int) -> None:
        pkt = self.cur
        self.state = TX
        self.medium.watch[self.node] = False
        self._bump()
        pkt.attempts += 1
        if pkt.t_first_tx_ns is None:
            pkt.t_first_tx_ns = now
        dur = self.t.data_airtime_ns(pkt.size_bytes, pkt.rate_mbps)
        frame = Frame(fid=0, kind=DATA, src=self.node, dst=pkt.dst, rate_mbps=pkt.rate_mbps,
                      duration_ns=dur, seq=pkt.seq, packet=pkt)
        self.net.transmit(frame, now)

    def on_tx_end(self, frame: Frame, now: int) -> None:
        """Our frame left the air at ``now``."""
        if frame.kind == ACK:
            return
        if frame.dst == BROADCAST:
            self._finish(now, "sent")
            return
        self.state = WAIT_ACK
        self.awaiting_ack_frame = False
        self._bump()
        self.net.call_at(now + self.t.ack_timeout_ns, self._on_ack_timeout, self.token)

    def _on_ack_timeout(self, now: int, token: int) -> None:
        if token != self.token or self.state != WAIT_ACK:
            return
        if self.medium.receiving_from(self.node, self.cur.dst, ACK):
            self.awaiting_ack_frame = True  # its PHY-RXSTART came in time; decide at its end
            return
        self.ack_timeout_end = now
        self._failure(now)

    def on_ack(self, frame: Frame, now: int) -> None:
        """An ACK addressed to us was decoded at ``now``."""
        if self.state == WAIT_ACK and frame.src == self.cur.dst:
            self._bump()
            self._finish(now, "acked")

    def on_rx_failed(self, now: int) -> None:
        """A frame we were locked onto was lost; matters only if it was the awaited ACK."""
        if self.state == WAIT_ACK and self.awaiting_ack_frame:
            self._failure(now)

    def _failure(self, now: int) -> None:
        self.failures += 1
        self.awaiting_ack_frame = False
        if self.failures >= self.t.short_retry_limit:
            self._finish(now, "dropped_retry")
            return
        self.cw = min(2 * self.cw + 1, self.t.cw_max)
        self._draw()
        self._contend(now)

    def _finish(self, now: int, status: str) -> None:
        pkt, self.cur = self.cur, None
        self.awaiting_ack_frame = False
        self.cw = self.t.cw_min
        self._draw()
        self._load_next(now)
        self._contend(now)
        self.net.packet_done(pkt, status, now)

    # -- receiver side -----------------------------------------------------------------------------
    def on_data_rx(self, frame: Frame, now: int) -> bool:
        """A unicast data frame for us was decoded at ``now``: ACK it after SIFS.

        Returns False for a duplicate (same sender and sequence number as the last one), which
        is acknowledged but must not be delivered again.
        """
        self.net.call_at(now + self.t.sifs_ns, self._send_ack, frame.src, frame.rate_mbps)
        if self.last_seq.get(frame.src) == frame.seq:
            return False
        self.last_seq[frame.src] = frame.seq
        return True

    def _send_ack(self, now: int, dst: int, data_rate: int) -> None:
        if self.medium.tx_active[self.node]:
            return  # cannot happen under DCF timing (a receiver never transmits within SIFS)
        rate = ack_rate(data_rate)
        frame = Frame(fid=0, kind=ACK, src=self.node, dst=dst, rate_mbps=rate,
                      duration_ns=self.t.ack_airtime_ns(rate))
        self.net.transmit(frame, now)
