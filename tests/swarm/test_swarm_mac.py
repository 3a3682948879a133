"""DCF MAC and SINR PHY behaviour on small fixed topologies, against hand-derived timelines."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.errors import NetworkError
from testbed.swarm.mobility import StaticPositions
from testbed.swarm.network import BROADCAST, Delivery, Network, NetworkConfig

US = 1000
# Hand-worked 802.11a numbers (see test_swarm_timing): 264-byte MSDU → 300-byte MPDU.
DATA6, ACK6 = 424 * US, 44 * US  # 6 Mbit/s data, ACK at 6 Mbit/s
DATA54, ACK24 = 68 * US, 28 * US  # 54 Mbit/s data, ACK at 24 Mbit/s
SIFS, DIFS, SLOT = 16 * US, 34 * US, 9 * US


def _net(pos, sigma=0.0, seed=0, exponent=2.0, **cfg) -> tuple[Network, list[Delivery]]:
    ch = LogDistanceChannel(shadowing_sigma_db=sigma, exponent=exponent)
    pos = np.asarray(pos, dtype=float)
    net = Network(len(pos), StaticPositions(pos), ch, np.random.default_rng(seed),
                  NetworkConfig(**cfg))
    got: list[Delivery] = []
    net.add_receiver(got.append)
    return net, got


def test_unicast_on_idle_channel_takes_data_sifs_ack() -> None:
    # Medium idle for ≥ DIFS when the frame arrives: sent at once, no backoff (802.11-2016
    # §10.3.4.2). Delivered at the data frame's end, acked SIFS + ACK later.
    net, got = _net([[0, 0, 0], [10, 0, 0]])
    trace = []
    net.add_frame_observer(lambda f, out: trace.append((f.kind, f.src, f.t_start_ns,
                                                        f.duration_ns, out.ok.tolist())))
    net.call_at(1_000 * US, lambda now: net.send(0, 1, 264))
    net.call_at(3_000 * US, lambda now: net.send(0, 1, 264, rate_mbps=54))
    net.run(0.01)
    t0, t1 = 1_000 * US, 3_000 * US
    assert trace == [(0, 0, t0, DATA6, [1]), (1, 1, t0 + DATA6 + SIFS, ACK6, [0]),
                     (0, 0, t1, DATA54, [1]), (1, 1, t1 + DATA54 + SIFS, ACK24, [0])]
    p6, p54 = net.packets
    assert p6.status == p54.status == "acked" and p6.attempts == p54.attempts == 1
    assert p6.t_first_tx_ns == 1_000 * US
    assert p6.t_delivered_ns - p6.t_enqueue_ns == DATA6
    assert p6.t_done_ns - p6.t_enqueue_ns == DATA6 + SIFS + ACK6  # 484 µs
    assert p54.t_done_ns - p54.t_enqueue_ns == DATA54 + SIFS + ACK24  # 112 µs
    assert [d.receivers.tolist() for d in got] == [[1], [1]]


def test_frame_arriving_before_difs_waits_difs_without_backoff() -> None:
    # At t = 0 the medium has been idle for 0 s: the frame waits DIFS, then goes (518 µs total,
    # about 0.54 ms with its ACK).
    net, _ = _net([[0, 0, 0], [10, 0, 0]])
    p = net.send(0, 1, 264)
    net.run(0.01)
    assert p.t_first_tx_ns == DIFS
    assert p.t_done_ns == DIFS + DATA6 + SIFS + ACK6


def test_broadcast_gets_no_ack_and_no_retry() -> None:
    # Node 2 is out of range (1000 m, mean power −86.7 dBm < −82 dBm sensitivity, σ = 0).
    net, got = _net([[0, 0, 0], [10, 0, 0], [1000, 0, 0]])
    net.call_at(1_000 * US, lambda now: net.send(0, BROADCAST, 264))
    net.run(0.01)
    (p,) = net.packets
    assert p.status == "sent" and p.attempts == 1 and p.n_received == 1
    assert p.t_done_ns - p.t_enqueue_ns == DATA6
    assert net.counters.ack_frames == 0 and net.counters.data_frames == 1
    assert got[0].receivers.tolist() == [1]
    # RSSI reported = the channel's mean power at 10 m (σ = 0): P0 − 20·log10(10).
    assert got[0].rssi_dbm[0] == pytest.approx(net.channel.p0_dbm - 20.0)


def test_unicast_out_of_range_is_retried_to_the_limit_then_dropped() -> None:
    net, got = _net([[0, 0, 0], [1000, 0, 0]])
    p = net.send(0, 1, 264)
    net.run(1.0)
    assert p.status == "dropped_retry" and p.attempts == 7  # dot11ShortRetryLimit
    assert not got and net.counters.dropped_retry == 1
    # Lower bound on the time: 7 × (data + ACKTimeout) + 6 × DIFS after the initial DIFS.
    assert p.t_done_ns - p.t_enqueue_ns >= DIFS + 7 * (DATA6 + 50 * US) + 6 * DIFS


def test_queue_overflow_drops_tail() -> None:
    net, _ = _net([[0, 0, 0], [10, 0, 0]], queue_limit=5)
    pkts = [net.send(0, BROADCAST, 100) for _ in range(10)]
    # one in service + five queued; the last four are dropped at once
    assert [p.status for p in pkts[6:]] == ["dropped_queue"] * 4
    net.run(0.1)
    assert [p.status for p in pkts[:6]] == ["sent"] * 6
    assert net.counters.dropped_queue == 4


def test_receiver_beyond_sensitivity_gets_nothing() -> None:
    net, got = _net([[0, 0, 0], [700, 0, 0]])  # mean −83.6 dBm < −82 dBm, σ = 0
    for k in range(20):
        net.call_at(k * 5_000 * US, lambda now: net.send(0, BROADCAST, 264))
    net.run(0.2)
    assert not got and net.counters.broadcast_sent == 20


def test_reception_probability_matches_the_shadowing_law() -> None:
    # σ = 5/√10 dB per-packet shadowing: P(received) = Φ((P̄(d) − S)/σ) (scipy's normal CDF),
    # since at the sensitivity the SNR equals the 6 Mbit/s SINR threshold (9 dB). d chosen so
    # that the margin is +0.5 σ. Binomial tolerance: 4.5 σ_binomial over 3000 broadcasts.
    ch = LogDistanceChannel()
    sigma = ch.shadowing_sigma_db
    d = 10 ** ((ch.p0_dbm - (ch.sensitivity_dbm + 0.5 * sigma)) / 20.0)
    net, got = _net([[0, 0, 0], [d, 0, 0]], sigma=sigma, seed=3)
    n = 3000
    for k in range(n):
        net.call_at(k * 1_000 * US, lambda now: net.send(0, BROADCAST, 100))
    net.run(n * 1e-3 + 0.01)
    p = stats.norm.cdf(0.5)
    assert len(got) / n == pytest.approx(p, abs=4.5 * math.sqrt(p * (1 - p) / n))


def test_hidden_terminals_collide_at_the_middle_receiver() -> None:
    # A and C are 1000 m apart (cannot sense each other), B in the middle hears both at
    # −80.7 dBm: overlapping frames give SINR ≈ 0 dB < 9 dB, B decodes neither.
    net, got = _net([[-500, 0, 0], [0, 0, 0], [500, 0, 0]])
    net.call_at(1_000 * US, lambda now: net.send(0, BROADCAST, 264))
    net.call_at(1_100 * US, lambda now: net.send(2, BROADCAST, 264))
    net.call_at(5_000 * US, lambda now: net.send(0, BROADCAST, 264))  # alone: received
    net.run(0.01)
    assert [(d.packet.pid, d.receivers.tolist()) for d in got] == [(2, [1])]
    assert net.medium.counters.rx_sinr_fail == 1  # B locked onto A's frame and lost it
    assert net.medium.counters.rx_not_locked == 1  # C's frame arrived while B was locked


def test_capture_of_the_stronger_first_frame() -> None:
    # Path-loss exponent 3 (range ≈ 70 m). B at 0, C 5 m away (−47.7 dBm at B), A 66 m away
    # (−81.3 dBm at B) and 71 m from C (−82.2 dBm: A and C are hidden from each other).
    # C first: B is locked on C, A's frame adds interference, SINR ≈ 33 dB ≥ 9 dB → captured.
    # A first: B is locked on A's weak frame, which C's frame destroys (−34 dB), and B does
    # not re-lock onto C (no frame-capture re-sync): nothing decoded.
    pos = [[-66, 0, 0], [0, 0, 0], [5, 0, 0]]
    net, got = _net(pos, exponent=3.0)
    net.call_at(1_000 * US, lambda now: net.send(2, BROADCAST, 264))
    net.call_at(1_100 * US, lambda now: net.send(0, BROADCAST, 264))
    net.call_at(5_000 * US, lambda now: net.send(0, BROADCAST, 264))
    net.call_at(5_100 * US, lambda now: net.send(2, BROADCAST, 264))
    net.run(0.01)
    assert [(d.packet.pid, d.receivers.tolist()) for d in got] == [(0, [1])]


@pytest.mark.slow
def test_backoff_freezes_while_the_medium_is_busy() -> None:
    # Each round: A broadcasts; B and C get a frame during A's transmission, find the medium
    # busy and draw counters k_B, k_C ~ U{0..15}. The smaller one transmits at
    # A_end + DIFS + k_min·slot; the other freezes during that frame and needs only its
    # remaining k_max − k_min slots after the next DIFS. So the idle slots counted by the later
    # station over both idle periods equal its drawn counter k_max. For two independent draws
    # with k_B ≠ k_C, P(k_max = k) = 2k/240 (k = 1..15), and ties (collisions) have P = 1/16.
    # Without freezing (fresh draws, or counting through busy time) the law would differ.
    net, _ = _net([[0, 0, 0], [5, 0, 0], [0, 5, 0]], seed=11)
    rounds = 2000
    period = 5_000 * US
    for r in range(rounds):
        t = 1_000 * US + r * period
        net.call_at(t, lambda now: net.send(0, BROADCAST, 264))
        net.call_at(t + 100 * US, lambda now: (net.send(1, BROADCAST, 264),
                                               net.send(2, BROADCAST, 264)))
    net.run(1e-3 + rounds * period / 1e9)
    pk = net.packets
    kmax, ties = [], 0
    for r in range(rounds):
        a, b, c = pk[3 * r: 3 * r + 3]
        a_end = a.t_first_tx_ns + DATA6
        first, second = sorted((b, c), key=lambda p: p.t_first_tx_ns)
        if first.t_first_tx_ns == second.t_first_tx_ns:
            ties += 1
            continue
        k1, rem1 = divmod(first.t_first_tx_ns - a_end - DIFS, SLOT)
        k2, rem2 = divmod(second.t_first_tx_ns - (first.t_first_tx_ns + DATA6) - DIFS, SLOT)
        assert rem1 == rem2 == 0 and k1 >= 0 and k2 >= 1
        kmax.append(k1 + k2)
    assert ties / rounds == pytest.approx(1 / 16, abs=4.5 * math.sqrt((1 / 16) * (15 / 16)
                                                                        / rounds))
    counts = np.bincount(kmax, minlength=16)[1:16]
    expected = np.array([2 * k / 240 for k in range(1, 16)]) * len(kmax)
    assert stats.chisquare(counts, expected).pvalue > 1e-3


def test_nodes_move_between_transmissions() -> None:
    # Node 1 flies away from node 0 at 100 m/s from 500 m; σ = 0, so broadcasts (every 10 ms)
    # are received exactly while the distance is below the mean range (≈ 580 m → t ≈ 0.8 s).
    class Receding:
        n = 2

        def positions(self, t: float) -> np.ndarray:
            return np.array([[0.0, 0.0, 0.0], [500.0 + 100.0 * t, 0.0, 0.0]])

    ch = LogDistanceChannel(shadowing_sigma_db=0.0)
    net = Network(2, Receding(), ch, np.random.default_rng(0))
    got: list[Delivery] = []
    net.add_receiver(got.append)
    for k in range(200):
        net.call_at(k * 10_000 * US, lambda now: net.send(0, BROADCAST, 100))
    net.run(2.0)
    t_cross = (ch.mean_range_m - 500.0) / 100.0
    last = max(d.packet.t_first_tx_ns for d in got) / 1e9
    assert t_cross - 0.01 <= last <= t_cross
    assert len(got) == math.floor(t_cross / 0.01) + 1


def test_bad_sends_raise() -> None:
    net, _ = _net([[0, 0, 0], [10, 0, 0]])
    with pytest.raises(NetworkError, match="src"):
        net.send(5, 1, 100)
    with pytest.raises(NetworkError, match="dst"):
        net.send(0, 0, 100)
    with pytest.raises(NetworkError, match="size_bytes"):
        net.send(0, 1, 0)
    with pytest.raises(NetworkError, match="rate"):
        net.send(0, 1, 100, rate_mbps=11)
    with pytest.raises(NetworkError, match="queue_limit"):
        NetworkConfig(queue_limit=-1)


def test_nav_protects_the_ack_from_a_node_hidden_from_the_receiver() -> None:
    # A (0 m) sends unicasts to B (−500 m). C (+100 m) hears A's data but not B (600 m away,
    # −82.3 dBm < −82 dBm), so it cannot sense B's ACK. C gets a frame during A's data: without
    # NAV it could transmit from DIFS (34 µs) after the data, inside the ACK (16–60 µs), and
    # destroy it at A. With NAV (SIFS + ACK from the overheard data frame) it waits until the
    # ACK is over, then DIFS + backoff: every unicast is acked at the first attempt.
    net, _ = _net([[0, 0, 0], [-500, 0, 0], [100, 0, 0]], seed=5)
    rounds = 300
    for r in range(rounds):
        t = 1_000 * US + r * 5_000 * US
        net.call_at(t, lambda now: net.send(0, 1, 264))
        net.call_at(t + 100 * US, lambda now: net.send(2, BROADCAST, 264))
    net.run(2.0)
    uni = [p for p in net.packets if p.src == 0]
    bc = [p for p in net.packets if p.src == 2]
    assert all(p.status == "acked" and p.attempts == 1 for p in uni)
    for u, b in zip(uni, bc, strict=True):
        data_end = u.t_first_tx_ns + DATA6
        waited = b.t_first_tx_ns - (data_end + SIFS + ACK6 + DIFS)
        assert waited >= 0 and waited % SLOT == 0


def test_eifs_after_a_corrupted_frame() -> None:
    # Hidden terminals A and C collide at B. B has a frame queued meanwhile; after the frame it
    # was locked onto (A's) ends in error, B waits EIFS (94 µs) before counting its backoff.
    # C's frame (−80.7 dBm at B) stays below the −62 dBm energy-detect threshold after that.
    net, _ = _net([[-500, 0, 0], [0, 0, 0], [500, 0, 0]], seed=2)
    rounds = 100
    for r in range(rounds):
        t = 1_000 * US + r * 5_000 * US
        net.call_at(t, lambda now: net.send(0, BROADCAST, 264))
        net.call_at(t + 100 * US, lambda now: (net.send(2, BROADCAST, 264),
                                               net.send(1, BROADCAST, 100)))
    net.run(1.0)
    for r in range(rounds):
        a, c, b = net.packets[3 * r: 3 * r + 3]
        assert (a.src, b.src, c.src) == (0, 1, 2) and a.n_received == 0
        waited = b.t_first_tx_ns - (a.t_first_tx_ns + DATA6 + 94 * US)
        assert waited >= 0 and waited % SLOT == 0 and waited <= 15 * SLOT


def test_lost_acks_cause_retries_but_no_duplicate_delivery() -> None:
    # A link at the edge of the range (mean margin +0.3σ, per-packet shadowing): data and ACK
    # are each lost with probability ≈ 0.38. A lost ACK after a decoded data frame makes the
    # sender retry; the receiver acknowledges the copy but must not deliver it twice.
    ch = LogDistanceChannel()
    d = 10 ** ((ch.p0_dbm - (ch.sensitivity_dbm + 0.3 * ch.shadowing_sigma_db)) / 20.0)
    net, got = _net([[0, 0, 0], [d, 0, 0]], sigma=ch.shadowing_sigma_db, seed=9)
    n = 400
    for k in range(n):
        net.call_at(k * 20_000 * US, lambda now: net.send(0, 1, 264))
    net.run(n * 0.02 + 0.1)
    pids = [dv.packet.pid for dv in got]
    assert len(pids) == len(set(pids))  # each packet delivered at most once
    acked = [p for p in net.packets if p.status == "acked"]
    assert all(p.t_delivered_ns is not None and p.t_delivered_ns <= p.t_done_ns for p in acked)
    # Copies really happened: more data frames decoded at B than packets delivered.
    decoded_at_b = net.counters.ack_frames  # B sends one ACK per decoded data frame
    assert decoded_at_b > len(pids) + 20


def test_an_overheard_ack_for_another_station_is_not_taken_as_ours() -> None:
    # Capture geometry (exponent 3): C (5 m from B) and A (66 m, hidden from C) both send a
    # unicast to B, A 5 µs after C. B captures C's frame and ACKs C; A hears that ACK starting
    # before its own ACKTimeout expires, but it is addressed to C: A must count a failure and
    # retry (and then succeed), not wait forever.
    net, got = _net([[-66, 0, 0], [0, 0, 0], [5, 0, 0]], exponent=3.0)
    net.call_at(1_000 * US, lambda now: net.send(2, 1, 264))
    net.call_at(1_005 * US, lambda now: net.send(0, 1, 264))
    net.run(0.05)
    c_pkt, a_pkt = net.packets
    assert c_pkt.status == "acked" and c_pkt.attempts == 1
    assert a_pkt.status == "acked" and a_pkt.attempts == 2
    assert sorted(d.packet.pid for d in got) == [0, 1]


@pytest.mark.slow
def test_no_frame_is_ever_stuck_in_a_busy_network_with_hidden_terminals() -> None:
    # Liveness: 60 nodes in a 1500 m box (many hidden pairs), per-packet shadowing, mixed
    # broadcasts and unicasts at 6 and 24 Mbit/s. Every packet queued more than 0.5 s before the
    # end must be finished (acked, sent or dropped) — a stuck MAC state would leave it queued;
    # 0.5 s exceeds the worst case of 7 attempts with CW up to 1023 (≈ 7 × (0.5 + 9.2) ms) plus
    # queueing of the few frames per node.
    from testbed.swarm.mobility import RandomWaypoint, RandomWaypointConfig

    rng = np.random.default_rng(17)
    n = 60
    mob = RandomWaypoint(n, RandomWaypointConfig(box_m=(1500.0, 1500.0, 150.0), v_max=60.0),
                         rng)
    net = Network(n, mob, LogDistanceChannel(), np.random.default_rng(18))
    app = np.random.default_rng(19)
    t_end = 3.0
    for t in np.sort(app.uniform(0, t_end, 3000)):
        src = int(app.integers(n))
        dst = BROADCAST if app.random() < 0.5 else int((src + 1 + app.integers(n - 1)) % n)
        rate = 6 if app.random() < 0.5 else 24
        net.call_at(round(t * 1e9), lambda now, s=src, d=dst, r=rate:
                    net.send(s, d, int(app.integers(50, 1500)), rate_mbps=r))
    net.run(t_end)
    old = [p for p in net.packets if p.t_enqueue_ns < (t_end - 0.5) * 1e9]
    assert len(old) > 2000
    assert all(p.status != "queued" for p in old)
    st = {p.status for p in net.packets}
    assert {"acked", "sent", "dropped_retry"} <= st
    for p in net.packets:
        if p.t_delivered_ns is not None:
            assert p.t_enqueue_ns <= p.t_first_tx_ns < p.t_delivered_ns <= p.t_done_ns


@pytest.mark.parametrize(("target_db", "decoded"), [(9.3, True), (8.7, False)])
def test_sinr_threshold_decides_an_overlapped_frame(target_db: float, decoded: bool) -> None:
    # Exponent 3, σ = 0. B at 0, C at 24 m sends first; A on the other side, hidden from C
    # (A–C > 69.6 m), overlaps the whole frame. A's distance is solved so that the SINR at B,
    # S / (N + I) from the channel's mean powers, is target_db; 6 Mbit/s needs 9 dB
    # (sensitivity −82 dBm − noise floor −91 dBm).
    ch = LogDistanceChannel(shadowing_sigma_db=0.0, exponent=3.0)
    s_mw = 10 ** (ch.mean_rx_power_dbm(24.0) / 10)
    n_mw = 10 ** (ch.noise_floor_dbm / 10)
    i_mw = s_mw / 10 ** (target_db / 10) - n_mw
    d_a = 10 ** ((ch.p0_dbm - 10 * math.log10(i_mw)) / 30.0)
    assert d_a + 24.0 > ch.mean_range_m  # hidden
    net, got = _net([[-d_a, 0, 0], [0, 0, 0], [24, 0, 0]], exponent=3.0)
    net.call_at(1_000 * US, lambda now: net.send(2, BROADCAST, 264))
    net.call_at(1_000 * US + 1, lambda now: net.send(0, BROADCAST, 1000))  # longer: covers it
    net.run(0.01)
    at_b = [d.packet.src for d in got if 1 in d.receivers.tolist()]
    assert at_b == ([2] if decoded else [])
