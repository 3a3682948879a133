"""802.11a airtime and interframe spaces against hand-worked IEEE 802.11-2016 arithmetic."""

from __future__ import annotations

import pytest

from testbed.swarm.errors import NetworkError
from testbed.swarm.timing import Dot11aTiming, ack_rate, ofdm_airtime_ns


@pytest.mark.parametrize(
    ("length", "rate", "expected_us"),
    [
        # TXTIME = 16 + 4 + 4·ceil((16 + 8·L + 6)/N_DBPS), worked by hand:
        (14, 6, 44),  # ACK: 134 bits / 24 → 6 symbols → 20 + 24
        (14, 24, 28),  # 134 / 96 → 2 symbols
        (300, 6, 424),  # 2422 / 24 = 100.9 → 101 symbols → 20 + 404
        (300, 54, 68),  # 2422 / 216 = 11.2 → 12 symbols → 20 + 48
        (1536, 54, 248),  # 12310 / 216 = 56.99 → 57 symbols
        (100, 36, 44),  # the standard's Annex I example: 100 octets at 36 Mbit/s → 6 symbols
        (1, 6, 28),  # 30 bits → 2 symbols → 20 + 8
    ],
)
def test_ofdm_airtime(length: int, rate: int, expected_us: int) -> None:
    assert ofdm_airtime_ns(length, rate) == expected_us * 1000


def test_interframe_spaces() -> None:
    t = Dot11aTiming()
    assert t.difs_ns == 34_000  # SIFS + 2·slot
    assert t.eifs_ns == 94_000  # SIFS + DIFS + ACK at 6 Mbit/s (44 µs)
    assert t.ack_timeout_ns == 50_000  # SIFS + slot + aRxPHYStartDelay (25 µs)
    # a 264-byte MSDU becomes a 300-byte MPDU (24 header + 4 FCS + 8 LLC/SNAP)
    assert t.data_airtime_ns(264, 6) == 424_000


def test_ack_rate_is_highest_basic_rate_not_above() -> None:
    assert [ack_rate(r) for r in (6, 9, 12, 18, 24, 36, 48, 54)] == [6, 6, 12, 12, 24, 24, 24, 24]


def test_bad_rates_and_lengths_raise() -> None:
    with pytest.raises(NetworkError, match=r"802\.11a rate"):
        ofdm_airtime_ns(100, 11)
    with pytest.raises(NetworkError, match="bytes"):
        ofdm_airtime_ns(0, 6)
    with pytest.raises(NetworkError, match="cw_max"):
        Dot11aTiming(cw_min=31, cw_max=15)
