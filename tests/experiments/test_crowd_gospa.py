"""GOSPA (testbed.experiments.crowd_gospa) against its definition, evaluated by brute force."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.experiments.crowd_gospa import gospa


def brute_force(x: np.ndarray, y: np.ndarray, c: float, p: float, alpha: float) -> float:
    """Definition 1 of Rahmathullah et al. (2017): the minimum over every injection of the
    smaller set into the larger, d_c = min(d, c), plus c^p/α per unassigned point."""
    if len(x) > len(y):
        x, y = y, x
    m, n = len(x), len(y)
    best = math.inf
    for perm in itertools.permutations(range(n), m):
        s = sum(min(float(np.linalg.norm(x[i] - y[j])), c) ** p for i, j in enumerate(perm))
        best = min(best, s)
    if m == 0:
        best = 0.0
    return (best + c**p / alpha * (n - m)) ** (1 / p)


@pytest.mark.parametrize("alpha", [2.0, 1.0])
def test_gospa_equals_the_brute_force_minimum_on_random_small_sets(alpha):
    rng = np.random.default_rng(7)
    for _ in range(150):
        m, n = rng.integers(0, 6), rng.integers(0, 6)
        x = rng.uniform(0, 12, (m, 3))  # spread comparable to c: some pairs beyond the cut-off
        y = rng.uniform(0, 12, (n, 3))
        c = float(rng.uniform(1, 8))
        want = brute_force(x, y, c, 2.0, alpha)
        got = gospa(x, y, c=c, p=2.0, alpha=alpha).distance
        assert got == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_the_alpha_2_parts_add_up_to_the_metric():
    rng = np.random.default_rng(3)
    c = 5.0
    for _ in range(100):
        x = rng.uniform(0, 15, (rng.integers(0, 7), 3))
        y = rng.uniform(0, 15, (rng.integers(0, 7), 3))
        g = gospa(x, y, c=c)
        assert g.distance**2 == pytest.approx(g.localisation + c**2 / 2 * (g.missed + g.false))
        assert len(x) - g.missed == len(y) - g.false  # the same number of pairs on both sides


def test_hand_made_case():
    # one pair 3 m apart, one truth missed, two false estimates: 9 + 25/2 * 3 = 46.5
    x = [[0, 0, 0], [100, 0, 0]]
    y = [[3, 0, 0], [0, 50, 0], [0, -50, 0]]
    g = gospa(x, y, c=5.0)
    assert (g.missed, g.false) == (1, 2)
    assert g.distance == pytest.approx(math.sqrt(46.5))
    assert gospa([], [], c=5.0).distance == 0.0


@pytest.mark.parametrize("kwargs", [{"c": 0.0}, {"p": 0.5}, {"alpha": 3.0}])
def test_bad_parameters_are_typed_errors(kwargs):
    with pytest.raises(ConfigError):
        gospa([[0, 0, 0]], [[1, 0, 0]], **kwargs)
