"""IEEE 802.11a (OFDM, 20 MHz) timing: interframe spaces, contention windows and frame airtime.

All durations are integer **nanoseconds** (the simulator's clock unit: 802.11a times are whole
microseconds, so integer arithmetic keeps slot boundaries and simultaneous backoff expiries
exact). Sources: IEEE Std 802.11-2016 §17.4.4 (Table 17-21, OFDM PHY characteristics) and §17.3.2
(PPDU format, TXTIME equation 17-29):

    TXTIME = T_PREAMBLE + T_SIGNAL + T_SYM · ceil((16 + 8·LENGTH + 6) / N_DBPS)

with T_PREAMBLE = 16 µs, T_SIGNAL = 4 µs, T_SYM = 4 µs, 16 SERVICE bits and 6 tail bits, and
N_DBPS the data bits per OFDM symbol of the rate (Table 17-4).
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

from testbed.swarm.errors import NetworkError

US = 1_000  # ns per µs
SECOND = 1_000_000_000  # ns per s

#: Data bits per OFDM symbol for each 802.11a rate (Mbit/s), IEEE 802.11-2016 Table 17-4.
N_DBPS = {6: 24, 9: 36, 12: 48, 18: 72, 24: 96, 36: 144, 48: 192, 54: 216}
#: Mandatory rates, the basic rate set of an 802.11a BSS (IEEE 802.11-2016 §17.3.5.5).
BASIC_RATES = (6, 12, 24)
#: Receiver minimum input sensitivity (dBm) per rate, IEEE 802.11-2016 Table 17-18.
SENSITIVITY_DBM = {6: -82.0, 9: -81.0, 12: -79.0, 18: -77.0, 24: -74.0, 36: -70.0, 48: -66.0,
                   54: -65.0}


def ack_rate(data_rate_mbps: int) -> int:
    """Rate (Mbit/s) of the ACK answering a frame sent at ``data_rate_mbps``.

    The highest basic rate not above the data rate (IEEE 802.11-2016 §10.6.6.5.2).
    """
    check_rate(data_rate_mbps)
    return max(r for r in BASIC_RATES if r <= data_rate_mbps)


def check_rate(rate_mbps: int) -> int:
    """Return ``rate_mbps`` if it is an 802.11a rate, else raise :class:`NetworkError`."""
    if rate_mbps not in N_DBPS:
        raise NetworkError(f"rate {rate_mbps!r} Mbit/s is not an 802.11a rate "
                           f"(one of {sorted(N_DBPS)})")
    return rate_mbps


def ofdm_airtime_ns(length_bytes: int, rate_mbps: int) -> int:
    """Airtime (ns) of a PPDU carrying a ``length_bytes`` PSDU (MPDU incl. FCS) at ``rate_mbps``."""
    check_rate(rate_mbps)
    if isinstance(length_bytes, bool) or int(length_bytes) != length_bytes or length_bytes < 1:
        raise NetworkError(f"frame length must be a whole number of bytes >= 1, got "
                           f"{length_bytes!r}")
    bits = 16 + 8 * int(length_bytes) + 6
    n_sym = -(-bits // N_DBPS[rate_mbps])  # ceil
    return (16 + 4 + 4 * n_sym) * US


@dataclasses.dataclass(frozen=True)
class Dot11aTiming:
    """DCF timing and MAC constants (802.11a defaults; every value in µs or counts).

    - ``slot_us`` = 9, ``sifs_us`` = 16: IEEE 802.11-2016 Table 17-21.
    - DIFS = SIFS + 2·slot = 34 µs (§10.3.2.3.5).
    - ``cw_min`` = 15, ``cw_max`` = 1023: Table 17-21 (aCWmin, aCWmax).
    - ``rx_phy_start_delay_us`` = 25: aRxPHYStartDelay, Table 17-21; ACKTimeout = SIFS + slot
      + aRxPHYStartDelay = 50 µs (§10.3.2.9).
    - EIFS = SIFS + DIFS + ACK airtime at 6 Mbit/s = 16 + 34 + 44 = 94 µs (§10.3.2.3.7).
    - ``short_retry_limit`` = 7: dot11ShortRetryLimit (Annex C MIB default); a unicast frame is
      dropped after 7 failed transmissions.
    - ``mac_overhead_bytes`` = 36: 24-byte data-frame MAC header + 4-byte FCS (§9.3.2.1) +
      8-byte LLC/SNAP header (IEEE 802.2) added to every MSDU handed down by the upper layer.
    - ``ack_bytes`` = 14: ACK frame length incl. FCS (§9.3.1.4).
    """

    slot_us: int = 9
    sifs_us: int = 16
    cw_min: int = 15
    cw_max: int = 1023
    rx_phy_start_delay_us: int = 25
    short_retry_limit: int = 7
    mac_overhead_bytes: int = 36
    ack_bytes: int = 14

    def __post_init__(self) -> None:
        for name in ("slot_us", "sifs_us", "cw_min", "cw_max", "short_retry_limit", "ack_bytes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise NetworkError(f"timing.{name} must be an integer >= 1, got {v!r}")
        if self.cw_max < self.cw_min:
            raise NetworkError(f"timing.cw_max ({self.cw_max}) must be >= cw_min "
                               f"({self.cw_min})")
        for name in ("rx_phy_start_delay_us", "mac_overhead_bytes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise NetworkError(f"timing.{name} must be an integer >= 0, got {v!r}")

    @cached_property  # a constant of the frozen timing, read per MAC event
    def slot_ns(self) -> int:
        return self.slot_us * US

    @cached_property
    def sifs_ns(self) -> int:
        return self.sifs_us * US

    @cached_property
    def difs_ns(self) -> int:
        """DIFS = SIFS + 2·slot (ns)."""
        return self.sifs_ns + 2 * self.slot_ns

    @cached_property
    def eifs_ns(self) -> int:
        """EIFS = SIFS + DIFS + ACK airtime at the lowest mandatory rate, 6 Mbit/s (ns)."""
        return self.sifs_ns + self.difs_ns + self.ack_airtime_ns(6)

    @cached_property
    def ack_timeout_ns(self) -> int:
        """ACKTimeout = SIFS + slot + aRxPHYStartDelay (ns), counted from the data frame's end."""
        return self.sifs_ns + self.slot_ns + self.rx_phy_start_delay_us * US

    def data_airtime_ns(self, msdu_bytes: int, rate_mbps: int) -> int:
        """Airtime (ns) of a data frame carrying ``msdu_bytes`` of upper-layer payload."""
        return ofdm_airtime_ns(int(msdu_bytes) + self.mac_overhead_bytes, rate_mbps)

    def ack_airtime_ns(self, ack_rate_mbps: int) -> int:
        """Airtime (ns) of an ACK frame sent at ``ack_rate_mbps``."""
        return ofdm_airtime_ns(self.ack_bytes, ack_rate_mbps)
