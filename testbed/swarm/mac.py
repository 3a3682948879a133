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

from testbed.swarm.errors import NetworkError
from testbed.swarm.events import EventQueue
from testbed.swarm.mac_kernels import (
    ACK_END,
    BO,
    CONTEND,
    COUNT_START,
    EXPIRY,
    HEAP_SEQ,
    HEAP_T,
    IDLE,
    IMMEDIATE,
    LIVE_SEQ,
    LIVE_T,
    NONE,
    STATE,
    TOKEN,
    TX,
    WAIT_ACK,
    sense_and_react,
)
from testbed.swarm.packet import Packet
from testbed.swarm.phy import ACK, BROADCAST, DATA, Frame, Medium
from testbed.swarm.timing import Dot11aTiming, ack_rate


class MacHost(Protocol):
    """What a MAC needs of the network it serves (:class:`testbed.swarm.network.Network`):
    ``clock`` takes the backoff expiries directly, as deferred events (the MAC's hottest
    path, always in the future, so ``call_at``'s checks are skipped)."""

    medium: Medium
    clock: EventQueue
    mac_table: np.ndarray  # (n, NCOL) int64: every MAC's backoff state (mac_kernels)

    def call_at(self, t_ns: int, fn: Callable, *args) -> None: ...

    def transmit(self, frame: Frame, now: int) -> None: ...

    def packet_done(self, pkt: Packet, status: str, now: int) -> None: ...

class DcfMac:
    """DCF state machine of node ``node`` in network ``net`` (see the module docstring). Its
    backoff state is its row of ``net.mac_table`` (:mod:`~testbed.swarm.mac_kernels`), so
    that a carrier-sense change of many nodes is one compiled pass (:class:`CarrierSense`);
    the rest is attributes."""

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
        self.cw = timing.cw_min
        self.failures = 0
        self.awaiting_ack_frame = False
        self.seq = 0
        self.last_seq: dict[int, int] = {}
        self._clock = net.clock
        self._expiry_fn = self._on_expiry  # bound once: one expiry per idle turn of the medium
        self._slot_ns, self._difs_ns, self._eifs_ns = timing.slot_ns, timing.difs_ns, timing.eifs_ns
        # the row: state; bo (remaining backoff slots); immediate (deferring DIFS without a
        # backoff: access on an idle medium); S, the countdown's start (ns); E = S + bo·slot
        # (ns); a token bumped by every change that makes a scheduled callback stale; the ACK
        # timeout's end; and the backoff expiry as a deferred event (testbed.swarm.events):
        # the live one's (t, seq) and the one this MAC has on the heap. A live expiry later
        # than that entry waits off the heap until the entry pops, so a countdown frozen and
        # resumed by many busy periods puts one event on the heap instead of one per idle period
        self._r = r = net.mac_table[node]
        r[:] = NONE
        r[STATE], r[BO], r[IMMEDIATE], r[TOKEN] = IDLE, 0, 0, 0
        r[ACK_END] = -(10**18)

    @property
    def state(self) -> int:
        return int(self._r[STATE])

    @property
    def bo(self) -> int:
        return int(self._r[BO])

    @property
    def expiry(self) -> int | None:
        e = int(self._r[EXPIRY])
        return None if e == NONE else e

    # -- upper side --------------------------------------------------------------------------------
    def enqueue(self, pkt: Packet, now: int) -> bool:
        """Queue ``pkt``; False (and the packet dropped) when the interface queue is full."""
        if self.cur is not None and len(self.queue) >= self.queue_limit:
            return False
        self.queue.append(pkt)
        if self.cur is None:
            self._load_next(now)
            if self._r[STATE] == IDLE:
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
            r = self._r
            r[BO] = 0
            r[IMMEDIATE] = 1
            self._contend(now)

    # -- backoff -----------------------------------------------------------------------------------
    def _bump(self) -> None:
        """Make every scheduled callback stale: the token for the ACK timeout, and the live
        backoff expiry dropped (counted as the stale event it would have been if it never
        reached the heap)."""
        r = self._r
        r[TOKEN] += 1
        live_seq = r[LIVE_SEQ]
        if live_seq != NONE:
            r[LIVE_SEQ] = NONE
            if live_seq != r[HEAP_SEQ]:
                self._clock.count_unrun(int(r[LIVE_T]))

    def _draw(self) -> None:
        r = self._r
        r[BO] = int(self.rng.integers(0, self.cw + 1))
        r[IMMEDIATE] = 0

    def _count_start(self, now: int) -> int:
        i, m = self.node, self.medium
        ifs = self._eifs_ns if m.rx_error[i] else self._difs_ns
        s = int(m.idle_since[i]) + ifs
        a = int(self._r[ACK_END]) + self._difs_ns
        if a > s:
            s = a
        return s if s > now else now

    def _contend(self, now: int) -> None:
        r = self._r
        r[STATE] = CONTEND
        self.medium.watch[self.node] = True
        r[COUNT_START] = r[EXPIRY] = NONE
        self._bump()
        if not self.medium.busy[self.node]:
            self._schedule_expiry(now)

    def _schedule_expiry(self, now: int) -> None:
        self._bump()
        r = self._r
        s = self._count_start(now)
        e = s + int(r[BO]) * self._slot_ns
        r[COUNT_START] = s
        r[EXPIRY] = r[LIVE_T] = e
        seq = self._clock.take_seq()  # e >= s >= now: no past check needed
        r[LIVE_SEQ] = seq
        hs = int(r[HEAP_SEQ])
        if hs == NONE or (e, seq) < (int(r[HEAP_T]), hs):
            r[HEAP_T], r[HEAP_SEQ] = e, seq
            self._clock.push_keyed(e, seq, self._expiry_fn, (seq,))

    def on_idle(self, now: int) -> None:
        """The medium at this node turned idle at ``now``: resume the countdown."""
        if self._r[STATE] == CONTEND:
            self._schedule_expiry(now)

    def on_busy(self, now: int) -> None:
        """The medium at this node turned busy at ``now``: freeze the countdown."""
        r = self._r
        e = r[EXPIRY]
        if r[STATE] != CONTEND or e == NONE:
            return
        if now >= e:
            return  # counter reaches zero in this very slot: transmit (collision if others do)
        s = r[COUNT_START]
        if now > s:
            r[BO] -= (now - int(s)) // self._slot_ns
        self._bump()
        r[COUNT_START] = r[EXPIRY] = NONE
        if r[IMMEDIATE]:
            self._draw()

    def _on_expiry(self, now: int, seq: int) -> None:
        r = self._r
        live_seq = int(r[LIVE_SEQ])
        if r[HEAP_SEQ] == seq:
            r[HEAP_SEQ] = NONE
            if live_seq != NONE and live_seq != seq:  # the live expiry waited for this entry
                lt = int(r[LIVE_T])
                r[HEAP_T], r[HEAP_SEQ] = lt, live_seq
                self._clock.push_keyed(lt, live_seq, self._expiry_fn, (live_seq,))
        if live_seq != seq or r[STATE] != CONTEND:
            return  # stale: the countdown was frozen or the MAC moved on since
        r[LIVE_SEQ] = NONE
        r[BO] = r[IMMEDIATE] = 0
        r[COUNT_START] = r[EXPIRY] = NONE
        if self.cur is not None:
            self._transmit(now)
        else:
            r[STATE] = IDLE
            self.medium.watch[self.node] = False

    # -- transmission ------------------------------------------------------------------------------
    def _transmit(self, now: int) -> None:
        pkt = self.cur
        self._r[STATE] = TX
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
        self._r[STATE] = WAIT_ACK
        self.awaiting_ack_frame = False
        self._bump()
        self.net.call_at(now + self.t.ack_timeout_ns, self._on_ack_timeout, int(self._r[TOKEN]))

    def _on_ack_timeout(self, now: int, token: int) -> None:
        if token != self._r[TOKEN] or self._r[STATE] != WAIT_ACK:
            return
        if self.medium.receiving_from(self.node, self.cur.dst, ACK):
            self.awaiting_ack_frame = True  # its PHY-RXSTART came in time; decide at its end
            return
        self._r[ACK_END] = now
        self._failure(now)

    def on_ack(self, frame: Frame, now: int) -> None:
        """An ACK addressed to us was decoded at ``now``."""
        if self._r[STATE] == WAIT_ACK and frame.src == self.cur.dst:
            self._bump()
            self._finish(now, "acked")

    def on_rx_failed(self, now: int) -> None:
        """A frame we were locked onto was lost; matters only if it was the awaited ACK."""
        if self._r[STATE] == WAIT_ACK and self.awaiting_ack_frame:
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


class CarrierSense:
    """The medium's carrier-sense check with the MACs' reactions as one compiled pass
    (:func:`~testbed.swarm.mac_kernels.sense_and_react`), a drop-in for the per-node path
    (:meth:`~testbed.swarm.phy.Medium.sense_per_node` calling each changed node's
    :meth:`DcfMac.on_busy` / :meth:`DcfMac.on_idle`): the same states, event seqs, heap
    entries, counter draws and event counts. ``macs[i]`` is node ``i``'s MAC, its row in
    ``table``."""

    def __init__(self, medium: Medium, macs: list[DcfMac], table: np.ndarray,
                 clock: EventQueue, timing: Dot11aTiming):
        if len(macs) != medium.n or table.shape[0] != medium.n:
            raise NetworkError(f"carrier sense: {len(macs)} MACs and {table.shape[0]} table rows "
                             f"for {medium.n} nodes")
        self.medium, self.macs, self.table, self.clock = medium, macs, table, clock
        self._ifs = timing.slot_ns, timing.difs_ns, timing.eifs_ns
        # the kernel's array arguments, bound once (the medium updates them in place)
        m = medium
        self._arrays = (m.tx_active, m.lock, m.rx_total_mw, m.cs_mw, m.nav_until, m.busy,
                        m.idle_since, m.watch, m.rx_error, table)
        self._expiry_fns = [mac._expiry_fn for mac in macs]

    def __call__(self, now: int) -> None:
        clock = self.clock
        r = sense_and_react(now, *self._arrays, clock.last_seq + 1, clock.run_end, *self._ifs)
        kp, kd, kx, taken, before_end, *rest = r.tolist()
        if not (taken or kd or kx or before_end):
            return  # no countdown frozen or resumed
        clock.take_seqs(taken)
        clock.count_unrun_many(before_end, rest[3 * kp + kd:])
        fns, push = self._expiry_fns, clock.push_keyed
        for q in range(0, 3 * kp, 3):
            seq = rest[q + 2]
            push(rest[q + 1], seq, fns[rest[q]], (seq,))
        macs = self.macs
        for i in rest[3 * kp:3 * kp + kd]:
            macs[i]._draw()
