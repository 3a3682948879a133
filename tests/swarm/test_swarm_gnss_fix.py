"""The swarm GNSS's fix (its three draws taken in one call, the model's σ made once) gives
every fix, bias state and generator state exactly as the code it replaces (kept here as the
reference), for one node and for many."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.sensing.gnss import GnssErrorModel
from testbed.swarm.sensing import SwarmGnss


def _reference_fix(g: SwarmGnss, nodes, t, true_pos, true_vel):
    nodes = np.atleast_1d(np.asarray(nodes, np.intp))
    dt = t - g.t[nodes]
    m = g.model
    tau = m.bias_time_constant_s
    phi = np.exp(-np.maximum(dt, 0.0) / tau)[:, None]
    q = np.sqrt(-np.expm1(-2.0 * np.maximum(dt, 0.0) / tau))[:, None]
    k = nodes.size
    g.bias[nodes] = phi * g.bias[nodes] + q * m.bias_sigma * g.rng.standard_normal((k, 3))
    g.t[nodes] = t
    pos = np.asarray(true_pos, float).reshape(k, 3) + g.bias[nodes] + \
        m.white_sigma * g.rng.standard_normal((k, 3))
    vel = np.asarray(true_vel, float).reshape(k, 3) + \
        m.velocity_sigma * g.rng.standard_normal((k, 3))
    return pos, vel


@pytest.mark.parametrize("seed", range(4))
def test_fixes_equal_the_reference_bit_for_bit(seed):
    n = 30
    model = GnssErrorModel(horizontal_bias_sigma_m=1.0 + seed, vertical_white_sigma_m=0.7)
    ref = SwarmGnss(n, model, np.random.default_rng(seed))
    new = SwarmGnss(n, model, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 10)
    t = 0.0
    for _ in range(300):
        t += float(rng.choice([0.0, 1e-3, 0.1, 2.0]))
        nodes = [int(rng.integers(n))] if rng.random() < 0.7 else \
            rng.permutation(n)[: int(rng.integers(1, n))]
        p, v = rng.uniform(0, 300, (len(nodes), 3)), rng.normal(0, 20, (len(nodes), 3))
        a, b = _reference_fix(ref, nodes, t, p, v), new.fix(nodes, t, p, v)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(ref.bias, new.bias) and np.array_equal(ref.t, new.t)
    assert ref.rng.random() == new.rng.random()
