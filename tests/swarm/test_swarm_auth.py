"""Authenticated beacons in the swarm EC study (testbed.swarm.trust on testbed.trust.auth): packet
sizes against the wire format's table, the decoded content against the wire quantisation, forged,
replayed and stale packets rejected at every receiver, the AD gate, and honest runs with zero
rejections where every reception inside the gate is verified."""

import math
import zlib

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.sensing.gnss import STANDALONE
from testbed.swarm.sensing import GnssBeacon, SwarmGnss
from testbed.swarm.study import MethodSim, StudyConfig, make_swarm, run_seed
from testbed.swarm.trust import SwarmTrust, beacon_msdu_bytes
from testbed.trust.faults import FaultConfig
from testbed.trust.wire import PACKET_SIZE


def _trust(auth, n=4, **kw):
    gnss = SwarmGnss(n, STANDALONE, np.random.default_rng(0))
    return SwarmTrust(n, None, auth, gnss, ["quad", "hex", "fixed", "quad"][:n],
                      ["black", "white", "grey", "red"][:n], np.random.SeedSequence(5), True,
                      **kw)


def test_msdu_sizes_are_the_wire_formats_plus_udp_ipv4():
    # beacon_wire's table: 46-byte v1, 113-byte v2 with Ed25519, 65 with HMAC-SHA256-128; + 28
    assert beacon_msdu_bytes("none") == PACKET_SIZE + 28 == 74
    assert beacon_msdu_bytes("ed25519") == 113 + 28
    assert beacon_msdu_bytes("hmac") == 65 + 28
    for auth, size in (("ed25519", 113), ("hmac", 65)):
        b = _trust(auth).outgoing(GnssBeacon(1, 7, 2.0, np.array([100.0, 50.0, 60.0]),
                                             np.array([3.0, -4.0, 0.5])))
        assert len(b.packet) == size
    with pytest.raises(ConfigError, match="auth"):
        StudyConfig(auth="rsa")


@pytest.mark.parametrize("auth", ["ed25519", "hmac", "unsigned"])
def test_receivers_read_the_sent_fix_to_the_wire_quantisation(auth):
    tr = _trust(auth)
    pos, vel = np.array([250.0, -120.0, 80.0]), np.array([12.0, -7.0, 1.5])
    sent = tr.outgoing(GnssBeacon(2, 11, 3.25, pos, vel))
    rx, rssi, got = tr.incoming(3.26, np.array([0, 1, 3]), np.array([-60.0, -61, -62]), sent,
                                np.array([[250.0, -100, 80]] * 4))
    assert rx.tolist() == [0, 1, 3] and rssi.tolist() == [-60.0, -61, -62]
    # wire grid (beacon_wire): 1e-7° lat/lon = 11.1 mm north (≤ 5.6 mm error), ≤ 5.6 mm east,
    # height 1 mm (≤ 0.5 mm); speed and climb 0.01 m/s (≤ 5 mm/s), course 0.01° (≤ 2.4 mm/s at
    # 13.9 m/s); timestamp 1 µs
    np.testing.assert_allclose(got.position[:2], pos[:2], atol=5.7e-3)
    assert abs(got.position[2] - pos[2]) < 0.6e-3
    assert np.linalg.norm(got.velocity - vel) < math.sqrt(2 * 5e-3**2 + 2.5e-3**2 + 5e-3**2)
    assert abs(got.t_s - 3.25) <= 0.5e-6 and got.seq == 11 and got.node == 2
    if auth != "unsigned":
        assert tr.row()["auth_accepted"] == 3
    else:
        assert len(sent.packet) == PACKET_SIZE and beacon_msdu_bytes(auth) == 74


def test_forged_replayed_and_stale_packets_are_rejected_at_every_receiver():
    tr = _trust("ed25519")
    near = np.zeros((4, 3))
    rx, rssi = np.array([0, 2, 3]), np.full(3, -60.0)
    b = tr.outgoing(GnssBeacon(1, 3, 1.0, np.zeros(3), np.ones(3)))
    bad = bytearray(b.packet)
    bad[50] ^= 0x01  # a bit of the signature; a forger fixes the CRC-32 (not security)
    bad[-4:] = zlib.crc32(bytes(bad[:-4])).to_bytes(4, "big")
    forged = GnssBeacon(1, 3, 1.0, b.position, b.velocity, packet=bytes(bad))
    assert tr.incoming(1.01, rx, rssi, forged, near)[0].size == 0
    assert tr.incoming(1.01, rx, rssi, b, near)[0].tolist() == [0, 2, 3]  # the genuine one
    assert tr.incoming(1.02, rx, rssi, b, near)[2] is None  # the same packet again
    old = tr.outgoing(GnssBeacon(1, 4, 1.1, np.zeros(3), np.ones(3)))
    assert tr.incoming(1.1 + 0.6, rx, rssi, old, near)[0].size == 0  # > max_age 0.5 s
    row = tr.row()
    assert (row["auth_forged"], row["auth_replayed"], row["auth_stale"]) == (3, 3, 3)
    assert row["auth_accepted"] == 3


def test_receivers_beyond_the_gate_discard_the_packet_unverified():
    tr = _trust("hmac", gate_m=120.0)
    b = tr.outgoing(GnssBeacon(0, 0, 0.5, np.zeros(3), np.zeros(3)))
    pos = np.array([[0, 0, 0], [119.0, 0, 0], [0, 121.0, 0], [0, 0, 300.0]])
    rx, _, got = tr.incoming(0.5, np.array([1, 2, 3]), np.full(3, -70.0), b, pos)
    assert rx.tolist() == [1] and got is not None
    row = tr.row()
    assert row["auth_gated_unverified"] == 2 and row["auth_accepted"] == 1


@pytest.mark.slow
@pytest.mark.parametrize("auth", ["ed25519", "hmac"])
def test_honest_run_rejects_nothing_and_verifies_every_reception_inside_the_gate(auth):
    cfg = StudyConfig(uavs=20, duration_s=1.0, methods=("dpi",), auth=auth)
    sim = MethodSim(cfg, make_swarm(cfg, run_seed(0, 20, 20.0, 0)), "dpi")
    receptions = []
    sim.net.add_receiver(lambda d: receptions.append(d.receivers.size)
                         if d.packet.kind == "beacon" else None)
    row = sim.run()
    assert sum(v for k, v in row.items() if k.startswith("auth_")
               and k not in ("auth_accepted", "auth_gated_unverified")) == 0
    assert row["auth_accepted"] > 0
    assert row["auth_accepted"] + row["auth_gated_unverified"] == sum(receptions)
    assert 0.5 < row["mapping_accuracy"] <= 1


def test_a_clock_offset_beyond_the_skew_window_is_rejected_as_future():
    # FreshnessPolicy.max_clock_skew_s = 0.05 s: a sender 0.2 s ahead is refused by everyone
    cfg = StudyConfig(uavs=10, duration_s=1.0, methods=("dpi",), auth="hmac",
                      faults=FaultConfig(clock_offsets=(("10.0.0.1", 0.2),)))
    row = MethodSim(cfg, make_swarm(cfg, run_seed(0, 10, 20.0, 0)), "dpi").run()
    assert row["auth_future"] > 0 and row["auth_forged"] == row["auth_replayed"] == 0
