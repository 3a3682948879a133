"""Per-link shadowing: reciprocal, constant for static nodes, correlation exp(−Δ/d_c)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.errors import NetworkError
from testbed.swarm.mobility import StaticPositions
from testbed.swarm.network import BROADCAST, Delivery, Network, NetworkConfig
from testbed.swarm.phy import PhyConfig
from testbed.swarm.shadowing import CorrelatedShadowing


def test_reciprocal_and_frozen_for_static_nodes() -> None:
    # Static nodes, "per_link": A→B and B→A see the same shadowing, on every packet.
    pos = np.array([[0.0, 0, 0], [300.0, 0, 0]])
    net = Network(2, StaticPositions(pos), LogDistanceChannel(), np.random.default_rng(1),
                  NetworkConfig(phy=PhyConfig(shadowing="per_link")))
    got: list[Delivery] = []
    net.add_receiver(got.append)
    for k in range(10):
        net.call_at(k * 10**7, lambda now, s=k % 2: net.send(s, BROADCAST, 100))
    net.run(0.2)
    rssi = np.array([d.rssi_dbm[0] for d in got])
    assert len(got) == 10 and np.ptp(rssi) < 1e-9
    assert rssi[0] != pytest.approx(net.channel.mean_rx_power_dbm(300.0), abs=1e-6)


def test_correlation_decays_with_displacement() -> None:
    # 2000 independent links (node 0 to each other node); all others move by Δ between two
    # draws. Sample correlation of the two draws vs exp(−Δ/d_c); the s.e. of a sample
    # correlation is (1 − ρ²)/√n, tolerance 4.5 s.e. The marginal σ stays the channel's.
    n, sigma, d_c = 2001, 1.58, 37.0
    for delta in (10.0, 37.0, 100.0):
        sh = CorrelatedShadowing(n, sigma, d_c, np.random.default_rng(int(delta)))
        pos = np.zeros((n, 3))
        pos[1:, 0] = np.arange(1, n)
        a = sh.row(0, pos)[1:]
        pos[1:, 1] += delta
        b = sh.row(0, pos)[1:]
        rho = math.exp(-delta / d_c)
        r = np.corrcoef(a, b)[0, 1]
        assert r == pytest.approx(rho, abs=4.5 * (1 - rho**2) / math.sqrt(n - 1) + 1e-3)
        assert np.std(b) == pytest.approx(sigma, rel=4.5 / math.sqrt(2 * (n - 1)))


def test_bad_shadowing_config_raises() -> None:
    with pytest.raises(NetworkError, match="shadowing"):
        PhyConfig(shadowing="rayleigh")
    with pytest.raises(NetworkError, match="decorrelation"):
        PhyConfig(decorrelation_m=0.0)
