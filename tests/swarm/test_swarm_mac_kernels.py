"""The compiled carrier-sense pass (medium state and the MACs' countdown reactions in one pass
over the MAC table) leaves the medium, every MAC, the event heap, the event seqs and counts and
the backoff generators exactly as the per-node path (each changed node's ``on_busy`` /
``on_idle``) does, on random states and on whole runs."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.errors import NetworkError
from testbed.swarm.mac import CarrierSense
from testbed.swarm.mac_kernels import (
    ACK_END,
    BO,
    CONTEND,
    COUNT_START,
    EXPIRY,
    HEAP_SEQ,
    HEAP_T,
    IMMEDIATE,
    LIVE_SEQ,
    LIVE_T,
    NONE,
    STATE,
    TOKEN,
)
from testbed.swarm.mobility import StaticPositions
from testbed.swarm.network import BROADCAST, Network

SLOT = 9_000
NOW = 5_000_000


def _network(n: int, seed: int) -> Network:
    pos = np.random.default_rng(seed).uniform(0, 300, (n, 3))
    return Network(n, StaticPositions(pos), LogDistanceChannel(), np.random.default_rng(seed))


def _randomised(n: int, seed: int) -> Network:
    """A network in a random (self-consistent) state: medium, MAC rows, heap and clock."""
    net = _network(n, seed)
    rng = np.random.default_rng(seed + 1000)
    m, tab, clock = net.medium, net.mac_table, net.clock
    m.tx_active[:] = rng.random(n) < 0.1
    m.lock[:] = np.where(rng.random(n) < 0.1, rng.integers(0, 50, n), -1)
    m.rx_total_mw[:] = m.cs_mw * rng.choice([0.0, 0.5, 0.999, 1.0, 2.0, 0.0], n)
    m.nav_until[:] = NOW + rng.choice([-1, 0, 0, 1, 10_000], n)
    m.busy[:] = rng.random(n) < 0.5
    m.idle_since[:] = NOW - rng.integers(0, 200_000, n)
    m.rx_error[:] = rng.random(n) < 0.3
    tab[:, STATE] = rng.choice([0, CONTEND, CONTEND, CONTEND, 2, 3], n)
    m.watch[:] = (tab[:, STATE] == CONTEND) ^ (rng.random(n) < 0.1)
    tab[:, BO] = rng.integers(0, 32, n)
    tab[:, IMMEDIATE] = rng.random(n) < 0.3
    tab[:, TOKEN] = rng.integers(0, 100, n)
    tab[:, ACK_END] = np.where(rng.random(n) < 0.3, NOW - rng.integers(0, 60_000, n), -(10**18))
    start = NOW - rng.integers(0, 400_000, n)
    running = rng.random(n) < 0.7
    tab[:, COUNT_START] = np.where(running, start, NONE)
    tab[:, EXPIRY] = np.where(running, start + tab[:, BO] * SLOT
                              + rng.choice([0, 0, 1], n) * (NOW - start), NONE)
    clock._seq = 10_000
    clock._until = NOW + 100_000  # a run in progress: dropped expiries before and after its end
    for i, mac in enumerate(net.macs):
        u = rng.random()
        if u < 0.3:
            continue  # no expiry live, none on the heap
        live = (int(NOW + rng.integers(-10_000, 200_000)), int(rng.integers(1, 9_000)))
        tab[i, LIVE_T], tab[i, LIVE_SEQ] = live
        if u < 0.6:
            heap = live
        elif u < 0.8:
            heap = (int(NOW + rng.integers(0, 100_000)), int(rng.integers(1, 9_000)))
        else:
            continue  # live, waiting off the heap with nothing there (cannot last, harmless)
        tab[i, HEAP_T], tab[i, HEAP_SEQ] = heap
        clock.push_keyed(heap[0], heap[1], mac._expiry_fn, (heap[1],))
    return net


def _snapshot(net: Network) -> dict:
    m, clock = net.medium, net.clock
    return {
        "medium": [a.copy() for a in (m.busy, m.idle_since, m.watch, m.rx_error, m.lock)],
        "table": net.mac_table.copy(),
        "heap": sorted((t, s, fn.__self__.node, args) for t, s, fn, args in clock._heap),
        "seq": clock._seq, "virtual": clock._virtual, "later": sorted(clock._unrun_later),
        "draws": [int(mac.rng.integers(0, 1 << 30)) for mac in net.macs],  # generator states
    }


def _same(a: dict, b: dict) -> None:
    for x, y in zip(a["medium"], b["medium"], strict=True):
        assert np.array_equal(x, y)
    assert np.array_equal(a["table"], b["table"])
    assert {k: v for k, v in a.items() if k not in ("medium", "table")} == \
        {k: v for k, v in b.items() if k not in ("medium", "table")}


@pytest.mark.parametrize("seed", range(12))
def test_compiled_pass_equals_the_per_node_path_on_random_states(seed):
    n = (3, 40, 140)[seed % 3]
    ref, new = _randomised(n, seed), _randomised(n, seed)
    before = _snapshot(_randomised(n, seed))
    ref.medium.sense_per_node(NOW)
    new.medium.sense(NOW)
    assert isinstance(new.medium.sense, CarrierSense)
    a, b = _snapshot(ref), _snapshot(new)
    _same(a, b)
    if n > 3:  # the pass had work to do: countdowns frozen and resumed, expiries pushed
        assert not np.array_equal(a["table"], before["table"])
        assert a["seq"] > before["seq"] and a["heap"] != before["heap"]


def _traffic_run(per_node: bool) -> tuple:
    """A 30-node network under saturating broadcast and unicast traffic for 0.2 s."""
    net = _network(30, 7)
    if per_node:
        net.medium.sense = net.medium.sense_per_node
    rng = np.random.default_rng(3)
    trace = []
    net.add_frame_observer(lambda f, out: trace.append(
        (f.kind, f.src, f.dst, f.t_start_ns, out.ok.tolist(), out.failed.tolist())))
    for _ in range(600):
        src = int(rng.integers(30))
        dst = BROADCAST if rng.random() < 0.5 else int((src + 1 + rng.integers(29)) % 30)
        net.call_at(int(rng.integers(0, 200_000_000)),
                    lambda now, s=src, d=dst: net.send(s, d, 200))
    net.run(0.25)
    pk = [(p.status, p.attempts, p.t_done_ns, p.n_received) for p in net.packets]
    return trace, pk, net.clock.events, net.mac_table.tolist()


def test_a_run_with_the_compiled_pass_is_the_per_node_run():
    ref, new = _traffic_run(True), _traffic_run(False)
    assert len(ref[0]) > 600 and any(s == "acked" for s, *_ in ref[1])
    assert ref == new


def test_carrier_sense_refuses_a_table_of_another_size():
    net = _network(4, 0)
    with pytest.raises(NetworkError, match="table rows"):
        CarrierSense(net.medium, net.macs, net.mac_table[:3], net.clock, net.config.timing)
