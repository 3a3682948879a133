"""Association rules: the Mahalanobis distance against its formula, gating, global vs greedy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import mahalanobis
from scipy.stats import chi2

from pipeline.association import CosineAssociator, MahalanobisAssociator
from pipeline.errors import InputError


def _spd(rng, n):
    A = rng.normal(0, 1, (n, 3, 3))
    return A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(3)


def test_mahalanobis_cost_matches_scipy_inside_the_gate():
    rng = np.random.default_rng(0)
    y, h = rng.normal(0, 2, (6, 3)), rng.normal(0, 2, (5, 3))
    R, Ph = _spd(rng, 6), _spd(rng, 5)
    a = MahalanobisAssociator(0.999)
    d2 = a.cost(y, R, h, Ph)
    for k in range(6):
        for j in range(5):
            ref = mahalanobis(y[k], h[j], np.linalg.inv(R[k] + Ph[j])) ** 2
            if np.isfinite(d2[k, j]):
                assert d2[k, j] == pytest.approx(ref)
            else:  # pre-screened: the bound proves it is outside the gate
                assert ref > a.gate
    assert a.gate == pytest.approx(chi2.ppf(0.999, 3))


def test_mahalanobis_global_assignment_beats_greedy_and_gates():
    # two tracks, two measurements: greedy would give m0 to t0 (d² 0.81) and leave m1 with t1
    # (d² 16); the global optimum crosses them (1 + 1.21 < 0.81 + 16)
    h = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    y = np.array([[0.9, 0, 0], [-1.0, 0, 0]])
    I = np.broadcast_to(np.eye(3) * 0.5, (2, 3, 3)).copy()
    m = MahalanobisAssociator(0.99)(y, I, h, I)
    assert m.pairs() == [(0, 1), (1, 0)]
    far = MahalanobisAssociator(0.99)(y + 100, I, h, I)
    assert len(far) == 0


def test_cosine_takes_the_most_similar_direction_and_ignores_range():
    h = np.array([[10.0, 0, 0], [0.0, 10, 0]])
    y = np.array([[0.0, 50, 0.1], [30.0, 0.2, 0]])  # same bearings, other ranges
    I = np.broadcast_to(np.eye(3), (2, 3, 3)).copy()
    m = CosineAssociator()(y, I, h, I)
    assert m.pairs() == [(0, 1), (1, 0)]
    assert len(CosineAssociator()(np.array([[-10.0, 0, 0]]), I[:1], h, I)) == 0


def test_empty_and_bad_shapes():
    I = np.eye(3)[None]
    for a in (CosineAssociator(), MahalanobisAssociator()):
        assert len(a(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.ones((1, 3)), I)) == 0
        with pytest.raises(InputError):
            a(np.zeros((1, 2)), I, np.ones((1, 3)), I)
    with pytest.raises(InputError):
        MahalanobisAssociator(1.5)


def test_non_finite_inputs_and_singular_innovation_covariances_raise():
    I = np.eye(3)[None]
    for a in (CosineAssociator(), MahalanobisAssociator()):
        with pytest.raises(InputError, match="y"):
            a(np.full((1, 3), np.nan), I, np.ones((1, 3)), I)
        with pytest.raises(InputError, match="Ph"):
            a(np.ones((1, 3)), I, np.ones((1, 3)), np.full((1, 3, 3), np.inf))
    zero = np.zeros((1, 3, 3))  # S = 0: no Mahalanobis distance exists
    with pytest.raises(InputError, match="positive definite"):
        MahalanobisAssociator()(np.zeros((1, 3)), zero, np.zeros((1, 3)), zero)
