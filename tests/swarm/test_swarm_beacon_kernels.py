"""The compiled neighbour-table query gives the beacon service's relative speed exactly as the
numpy expression it replaces (kept here as the reference), on random tables of every fill."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.beacon_kernels import max_relative_speed_sq
from testbed.swarm.beacons import BeaconService
from testbed.swarm.mobility import StaticPositions
from testbed.swarm.network import Network


def _reference(heard_t, heard_v, t_min, own_v) -> float:
    fresh = heard_t >= t_min
    if not fresh.any():
        return 0.0
    rel = heard_v[fresh] - own_v
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", rel, rel))))


def _speed(heard_t, heard_v, t_min, own_v) -> float:
    found, sq = max_relative_speed_sq(heard_t, heard_v, t_min, own_v)
    return float(np.sqrt(sq)) if found else 0.0


def test_kernel_equals_the_numpy_expression_bit_for_bit():
    rng = np.random.default_rng(4)
    heard_v = rng.normal(0, 30, (140, 140, 3)) * rng.choice([1e-3, 1.0, 1e3], (140, 140, 1))
    checked = 0
    for _ in range(4000):
        node = int(rng.integers(140))
        heard_t = np.where(rng.random(140) < rng.random(), rng.uniform(0, 10, 140), -np.inf)
        own = rng.normal(0, 30, 3) * rng.choice([1e-3, 1.0, 1e3])
        t_min = float(rng.uniform(0, 10))
        want = _reference(heard_t, heard_v[node], t_min, own)
        assert _speed(heard_t, heard_v[node], t_min, own) == want
        checked += want > 0
    assert checked > 3000


def test_no_fresh_neighbour_gives_zero_and_nan_propagates():
    v = np.ones((3, 3))
    assert _speed(np.full(3, -np.inf), v, 0.0, np.zeros(3)) == 0.0
    v[1, 2] = np.nan
    assert np.isnan(_speed(np.zeros(3), v, 0.0, np.zeros(3)))
    assert np.isnan(_reference(np.zeros(3), v, 0.0, np.zeros(3)))


@pytest.mark.parametrize("seed", [0, 1])
def test_the_service_uses_it(seed):
    n = 12
    net = Network(n, StaticPositions(np.zeros((n, 3))), LogDistanceChannel(),
                  np.random.default_rng(seed))
    svc = BeaconService(net, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 7)
    svc.heard_t[:] = rng.uniform(0, 2, (n, n))
    svc.heard_velocity[:] = rng.normal(0, 20, (n, n, 3))
    for node in range(n):
        own = rng.normal(0, 20, 3)
        want = _reference(svc.heard_t[node], svc.heard_velocity[node],
                          1.5 - svc.cfg.neighbour_timeout_s, own)
        assert svc.relative_speed(node, 1.5, own) == want
