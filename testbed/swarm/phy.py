"""Shared-medium PHY of the swarm: per-packet channel draws, carrier sense and SINR reception.

One :class:`Medium` object holds the radio state of every node as numpy arrays; each
transmission start or end is one compiled pass over all nodes
(:mod:`~testbed.swarm.phy_kernels`) instead of a Python loop or a dozen array operations. The
channel is :class:`testbed.sensing.radio.LogDistanceChannel` (log-distance path loss,
log-normal shadowing). Model, with sources and assumptions:

- **Received power** of a frame at every node is drawn once per frame and receiver when the frame
  starts, from the positions at that instant (``mobility.positions``). By default
  (``shadowing="per_packet"``) shadowing is independent per packet and link, with no temporal or
  spatial correlation and no reciprocity (the radio model's and the paper's RSSI model,
  σ = 5/√10 dB). ``shadowing="per_link"`` instead keeps one reciprocal value per link that
  decorrelates with the distance its ends move (Gudmundson, :mod:`~testbed.swarm.shadowing`).
  The power is constant over the frame (a frame lasts < 2.5 ms,
  a UAV at 60 m/s moves < 15 cm in that time). The drawn power is the RSSI reported with a
  reception. Propagation delay is neglected (≤ 3 µs across the 600 m box, inside the 9 µs slot
  budget that 802.11 reserves for it as aAirPropagationTime).
- **Preamble detection / lock**: an idle receiver (not transmitting, not already receiving) locks
  onto a new frame when its power reaches the receiver sensitivity (−82 dBm, the 6 Mbit/s
  figure, since the PLCP header is always sent at 6 Mbit/s) and its SINR at the start reaches
  the 6 Mbit/s threshold. A locked receiver stays on its frame: a later, stronger frame is
  interference, not re-acquired (no "frame capture" re-sync, as ns-3's default PHY).
- **SINR over the whole frame**: interference is the sum in mW of every other overlapping
  frame's power at the receiver; the frame is decoded iff signal / (noise + max interference over
  the frame) ≥ the rate's threshold. Thresholds (dB) are the 802.11a minimum sensitivities
  (IEEE 802.11-2016 Table 17-18) minus the channel's noise floor (−91 dBm), i.e. the SNR at which
  the standard's sensitivity figures are specified: 9 dB at 6 Mbit/s … 26 dB at 54 Mbit/s.
  Capture follows: a frame survives an overlap when it stays that much above noise + interference.
- **Carrier sense (CCA)**: a node senses the medium busy while it transmits, while it is locked
  onto a frame (preamble detect, which at −82 dBm is the 802.11a CCA signal-detect level), while
  the summed power of all frames reaches the energy-detect threshold (−62 dBm, IEEE 802.11-2016
  §17.3.10.6: 20 dB above the minimum sensitivity), or while its NAV is set (virtual carrier
  sense from an overheard unicast's Duration field, covering SIFS + ACK).
- **Half duplex**: a node that starts to transmit abandons the frame it was receiving.

Times are integer ns; powers dBm outside, mW inside.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.errors import NetworkError
from testbed.swarm.phy_kernels import carrier_sense, distances_from, frame_end, frame_start
from testbed.swarm.shadowing import CorrelatedShadowing
from testbed.swarm.timing import SECOND, SENSITIVITY_DBM

DATA, ACK = 0, 1
BROADCAST = -1


@dataclasses.dataclass(frozen=True)
class PhyConfig:
    """Carrier-sense and reception parameters.

    - ``cs_threshold_dbm`` = −62 dBm: CCA energy-detect threshold (IEEE 802.11-2016
      §17.3.10.6, 20 MHz channel).
    - ``sinr_offset_db`` = 0 dB: added to every rate's SINR threshold (sensitivity − noise
      floor); an assumption knob for receivers better or worse than the standard's minimum.
    - ``shadowing`` = "per_packet": independent draws per packet (the paper's RSSI model), or
      "per_link": reciprocal, movement-correlated per-link shadowing.
    - ``decorrelation_m`` = 37 m: decorrelation distance of "per_link" shadowing. Assumption: no
      air-to-air figure found; 37 m is 3GPP TR 38.901 Table 7.5-6's LOS value for UMa/RMa.
    """

    cs_threshold_dbm: float = -62.0
    sinr_offset_db: float = 0.0
    shadowing: str = "per_packet"
    decorrelation_m: float = 37.0

    def __post_init__(self) -> None:
        if self.shadowing not in ("per_packet", "per_link"):
            raise NetworkError(f"phy.shadowing must be 'per_packet' or 'per_link', got "
                               f"{self.shadowing!r}")
        if not self.decorrelation_m > 0:
            raise NetworkError(f"phy.decorrelation_m must be > 0 m, got {self.decorrelation_m}")


def sinr_threshold_db(rate_mbps: int, noise_floor_dbm: float, offset_db: float = 0.0) -> float:
    """SINR (dB) a frame at ``rate_mbps`` needs: 802.11a sensitivity − noise floor + offset."""
    return SENSITIVITY_DBM[rate_mbps] - noise_floor_dbm + offset_db


@dataclasses.dataclass(eq=False, slots=True)
class Frame:
    """One PPDU on the air. ``dst`` is a node index or :data:`BROADCAST`; times in ns."""

    fid: int
    kind: int  # DATA or ACK
    src: int
    dst: int
    rate_mbps: int
    duration_ns: int
    seq: int = 0
    packet: Any = None
    t_start_ns: int = 0


@dataclasses.dataclass
class RxOutcome:
    """What happened to a frame at the receivers when it ended.

    ``ok``: indices (int array) of nodes that decoded it; ``rssi_dbm``: their received powers
    (dBm), same order; ``failed``: indices of nodes that were locked on it but lost it to
    interference (SINR below threshold).
    """

    ok: np.ndarray
    rssi_dbm: np.ndarray
    failed: np.ndarray


@dataclasses.dataclass
class PhyCounters:
    """Reception counters over all nodes and frames."""

    frames: int = 0
    rx_ok: int = 0
    rx_sinr_fail: int = 0  # locked, lost to interference (collision)
    rx_aborted: int = 0  # locked, abandoned because the receiver started to transmit
    rx_not_locked: int = 0  # power ≥ sensitivity but the receiver was busy or SINR too low


class Medium:
    """Radio state of ``n`` nodes sharing one channel.

    ``positions_at(t_s)`` returns ``(n, 3)`` positions (m); ``schedule(t_ns, fn)`` runs ``fn()``
    at time ``t_ns`` (used for NAV expiry). ``listeners`` (set by the network) is the list of the
    nodes' MACs: a node with ``watch[i]`` true gets ``on_busy(t_ns)`` / ``on_idle(t_ns)`` when its
    carrier-sense state changes (by :meth:`sense_per_node`, or by the pass put in ``sense``).
    """

    def __init__(self, n: int, channel: LogDistanceChannel, positions_at: Callable,
                 rng: np.random.Generator, config: PhyConfig, schedule: Callable):
        self.n = n
        self.channel = channel
        self.config = config
        self._positions_at = positions_at
        self._rng = rng
        self._schedule = schedule
        self.noise_mw = 10.0 ** (channel.noise_floor_dbm / 10.0)
        self.cs_mw = 10.0 ** (config.cs_threshold_dbm / 10.0)
        self.sens_dbm = channel.sensitivity_dbm
        self._thr = {r: 10.0 ** (sinr_threshold_db(r, channel.noise_floor_dbm,
                                                   config.sinr_offset_db) / 10.0)
                     for r in SENSITIVITY_DBM}
        self._lock_thr = self._thr[6]
        self._shadow = (CorrelatedShadowing(n, channel.shadowing_sigma_db,
                                            config.decorrelation_m, rng)
                        if config.shadowing == "per_link" else None)
        self.rx_total_mw = np.zeros(n)
        self.tx_active = np.zeros(n, dtype=bool)
        self.lock = np.full(n, -1, dtype=np.int64)
        self.lock_sig_mw = np.zeros(n)
        self.lock_max_interf_mw = np.zeros(n)
        self.rx_error = np.zeros(n, dtype=bool)  # last reception failed → EIFS
        self.nav_until = np.zeros(n, dtype=np.int64)
        self.busy = np.zeros(n, dtype=bool)
        self.idle_since = np.zeros(n, dtype=np.int64)
        self.watch = np.zeros(n, dtype=bool)
        self.listeners: list = []
        # the carrier-sense check run after every change of the air; a network may put in a
        # pass that does the listeners' reactions too (testbed.swarm.mac.CarrierSense)
        self.sense: Callable[[int], None] = self.sense_per_node
        self._active: dict[int, tuple[Frame, np.ndarray, np.ndarray]] = {}
        self.counters = PhyCounters()

    # -- carrier sense ---------------------------------------------------------------------------
    def sense_per_node(self, now: int) -> None:
        """The carrier-sense check (the default :attr:`sense`): every node's state
        recomputed, then each watched node that changed told, in node order."""
        listeners, busy = self.listeners, self.busy
        for i in carrier_sense(now, self.tx_active, self.lock, self.rx_total_mw, self.cs_mw,
                               self.nav_until, busy, self.idle_since, self.watch).tolist():
            if busy[i]:
                listeners[i].on_busy(now)
            else:
                listeners[i].on_idle(now)

    def set_nav(self, nodes: np.ndarray, until_ns: int, now: int) -> None:
        """Set the NAV of ``nodes`` (int array) to at least ``until_ns`` (virtual carrier sense)."""
        if nodes.size == 0:
            return
        self.nav_until[nodes] = np.maximum(self.nav_until[nodes], until_ns)
        self.sense(now)
        self._schedule(until_ns, self._nav_expired)

    def _nav_expired(self, now: int) -> None:
        self.sense(now)

    # -- transmissions ---------------------------------------------------------------------------
    def start(self, frame: Frame, now: int) -> None:
        """Put ``frame`` on the air at ``now`` (ns): draw its power at every node, update locks."""
        s = frame.src
        if self.tx_active[s]:
            raise NetworkError(f"node {s} started a transmission while already transmitting")
        pos = self._positions_at(now / SECOND)
        d = distances_from(np.asarray(pos, float), s)
        if self._shadow is None:
            rssi = self.channel.sample_rx_power_dbm(d, self._rng)
        else:
            rssi = self.channel.mean_rx_power_dbm(d) + self._shadow.row(s, pos)
        mw = 10.0 ** (rssi / 10.0)
        self._active[frame.fid] = (frame, mw, rssi)
        self.counters.frames += 1
        aborted, not_locked = frame_start(
            s, frame.fid, mw, rssi, self.rx_total_mw, self.tx_active, self.lock,
            self.lock_sig_mw, self.lock_max_interf_mw, self.sens_dbm, self._lock_thr,
            self.noise_mw)
        self.counters.rx_aborted += aborted
        self.counters.rx_not_locked += not_locked
        self.sense(now)

    def end(self, frame: Frame, now: int) -> RxOutcome:
        """Take ``frame`` off the air at ``now`` (ns) and return who decoded it."""
        _, mw, rssi = self._active.pop(frame.fid)
        self.tx_active[frame.src] = False
        ok, failed = frame_end(frame.fid, mw, bool(self._active), self.rx_total_mw, self.lock,
                               self.lock_sig_mw, self.lock_max_interf_mw, self.rx_error,
                               self._thr[frame.rate_mbps], self.noise_mw)
        self.counters.rx_ok += ok.size
        self.counters.rx_sinr_fail += failed.size
        self.sense(now)
        return RxOutcome(ok=ok, rssi_dbm=rssi[ok], failed=failed)

    def receiving_from(self, node: int, src: int, kind: int) -> bool:
        """Whether ``node`` is locked onto a frame of ``kind`` (DATA/ACK) from ``src`` that is
        addressed to ``node``, right now."""
        entry = self._active.get(int(self.lock[node]))
        if entry is None:
            return False
        f = entry[0]
        return f.src == src and f.kind == kind and f.dst == node
