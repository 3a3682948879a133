"""The beacon inbox's one-pass take of many receivers hands each receiver exactly the list the
per-receiver take (the code it replaces, kept here as the reference) gives, and leaves the
inbox in the same state; bad receivers or positions are refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.sensing.gnss import GnssErrorModel
from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.sensing import ADPID, BeaconInbox, GnssBeacon, SwarmGnss


def _reference_take(box: BeaconInbox, i: int, own_position: np.ndarray) -> list[ADPID]:
    """The per-receiver take as it was before the one-pass version."""
    if box._unbuilt:
        box._build_unbuilt()
    js = np.flatnonzero(box.new[i])
    if js.size == 0:
        return []
    box.new[i, js] = False
    seqs = box.seq[i, js]
    keep = np.linalg.norm(box.position[i, js] - own_position, axis=1) <= box.gate_m
    js, seqs = js[keep], seqs[keep]
    if js.size == 0:
        return []
    rng_m = box.channel.range_from_rssi(box.rssi[i, js])
    sigma = rng_m * box.channel.sigma_ln_range
    out = []
    for j, sq, r, sr in zip(js.tolist(), seqs.tolist(), rng_m.tolist(), sigma.tolist(),
                            strict=True):
        a = object.__new__(ADPID)
        a.__dict__.update((box._base.get((j, sq)) or box._adpid(j, sq)).__dict__)
        a.__dict__["rssi_range"] = r
        a.__dict__["rssi_range_sigma"] = sr
        out.append(a)
    return out


def _inbox(n: int, seed: int) -> BeaconInbox:
    """An inbox after a few rounds of random beacons (some with their own covariance)."""
    rng = np.random.default_rng(seed)
    gnss = SwarmGnss(n, GnssErrorModel(), np.random.default_rng(seed))
    box = BeaconInbox(n, gnss, LogDistanceChannel(), ["quad"] * n, ["red"] * n, 150.0)
    for k in range(3 * n):
        j = int(rng.integers(n))
        rx = np.flatnonzero(rng.random(n) < 0.4)
        rx = rx[rx != j]
        cov = np.diag(rng.uniform(1, 9, 3)) if rng.random() < 0.2 else None
        b = GnssBeacon(j, k, 0.01 * k, rng.uniform(0, 300, 3), rng.normal(0, 10, 3), cov)
        box.on_beacon(rx, rng.uniform(-95, -40, rx.size), b)
    return box


def _rows(lists):
    return [[{k: (v.tolist() if isinstance(v, np.ndarray) else v)
              for k, v in a.__dict__.items()} for a in ads] for ads in lists]


@pytest.mark.parametrize("seed", range(6))
def test_one_pass_take_equals_each_receivers_own_take(seed):
    n = 25
    ref, new = _inbox(n, seed), _inbox(n, seed)
    order = np.random.default_rng(seed).permutation(n)[: n - 3]  # some receivers, any order
    own = np.random.default_rng(seed + 1).uniform(0, 300, (n, 3))
    want = [_reference_take(ref, int(i), own[i]) for i in order]
    got = new.take_many(order, own[order])
    assert _rows(got) == _rows(want)
    assert sum(map(len, want)) > 20  # real work: many beacons inside the gate
    assert np.array_equal(ref.new, new.new) and ref.new.any()  # the rest left for later
    assert new.take(int(order[0]), own[order[0]]) == []  # taken once
    i = int(np.flatnonzero(ref.new.any(axis=1))[0])  # the single take is the same pass
    assert _rows([new.take(i, own[i])]) == _rows([_reference_take(ref, i, own[i])])


def test_take_many_refuses_repeated_receivers_and_misshaped_positions():
    box = _inbox(5, 0)
    with pytest.raises(ConfigError, match="distinct"):
        box.take_many([1, 1], np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="own_positions"):
        box.take_many([1, 2], np.zeros((3, 3)))
