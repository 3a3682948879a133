"""BIM and the baseline matchers against exact oracles (brute force, scipy, auction theory)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from pipeline.assignment import Matching, bottleneck, greedy, hungarian, objective
from pipeline.bim import bim_match
from pipeline.errors import InputError
from testbed.experiments.bim_study import f1_gap_study

VALUES = [0.0, 1.0, 1.0, 2.0, 3.5, 10.0, 1e6, np.inf]


def _valid(m: Matching, c: np.ndarray, gate=None):
    assert len(set(m.rows.tolist())) == len(m) and len(set(m.cols.tolist())) == len(m)
    v = c[m.rows, m.cols]
    assert np.isfinite(v).all()
    if gate is not None:
        assert (v <= gate).all()


def _max_card(mask):
    if 0 in mask.shape:
        return 0
    return int((maximum_bipartite_matching(csr_matrix(mask.astype(np.int8)),
                                           perm_type="column") >= 0).sum())


@st.composite
def cost_matrices(draw):
    kv, ka = draw(st.integers(0, 7)), draw(st.integers(0, 7))
    mode = draw(st.sampled_from(["values", "uniform", "inf_row"]))
    if mode == "uniform":
        seed = draw(st.integers(0, 2**32 - 1))
        c = np.random.default_rng(seed).uniform(1, 10, (kv, ka))
    else:
        c = np.array(draw(st.lists(st.sampled_from(VALUES), min_size=kv * ka,
                                   max_size=kv * ka)), float).reshape(kv, ka)
    if mode == "inf_row" and kv:
        c[draw(st.integers(0, kv - 1))] = np.inf
    return c


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(cost_matrices(), st.sampled_from(["auction", "paper"]), st.booleans(),
       st.sampled_from([None, 5.0]))
def test_bim_terminates_with_a_valid_matching(c, increment, exchange, gate):
    m = bim_match(c, increment=increment, exchange=exchange, gate=gate)
    _valid(m, c, gate)
    if increment == "auction" and gate is None and not exchange:
        # disallowed pairs cost more than every allowed sum and the auction is within N·ε of the
        # optimum, so it must reach the maximum cardinality of the allowed graph
        assert len(m) == _max_card(np.isfinite(c))
    if exchange:
        base = bim_match(c, increment=increment, exchange=False, gate=gate)
        if len(base):
            # each swap replaces (c_ij, c_pq) by two costs <= c_ij: the worst cost cannot rise
            assert c[m.rows, m.cols].max() <= c[base.rows, base.cols].max()
            assert len(m) == len(base)


def test_auction_is_within_n_epsilon_of_the_optimum():
    # Bertsekas: ε-complementary slackness bounds the sum gap by N·ε (N bidders).
    rng = np.random.default_rng(3)
    for _ in range(100):
        n, k = rng.integers(1, 15), rng.integers(1, 15)
        c = rng.uniform(1, 10, (n, k))
        m = bim_match(c, exchange=False)
        r, s = linear_sum_assignment(c)
        assert len(m) == min(n, k)
        assert c[m.rows, m.cols].sum() - c[r, s].sum() <= min(n, k) * 0.02 + 1e-9


@pytest.mark.slow
def test_default_bim_f1_within_one_percent_of_optimum():
    # Floor: 1000 random 20x20 instances, costs U[1, 10], exchange step included.
    res = f1_gap_study(n_instances=1000, size=20, seed=0)
    assert res["bim-auction+exchange"]["f1_gap"] < 0.01
    # the exchange step lowers the mean worst cost (its purpose)
    assert res["bim-auction+exchange"]["worst"] < res["bim-auction"]["worst"]


def test_exchange_reaches_a_fixed_point_of_the_paper_condition():
    rng = np.random.default_rng(4)
    for _ in range(30):
        c = rng.uniform(1, 10, (9, 9))
        m = bim_match(c)
        for a, b in itertools.permutations(range(len(m)), 2):
            i, j, p, q = m.rows[a], m.cols[a], m.rows[b], m.cols[b]
            hi, lo = max(c[i, q], c[p, j]), min(c[i, q], c[p, j])
            old_hi, old_lo = max(c[i, j], c[p, q]), min(c[i, j], c[p, q])
            assert not (c[i, j] >= hi and (hi < old_hi or (hi == old_hi and lo < old_lo)))


def _brute(c, key):
    n = c.shape[0]
    return min(key(c[np.arange(n), list(p)]) for p in itertools.permutations(range(n)))


def test_baselines_against_brute_force():
    rng = np.random.default_rng(5)
    for _ in range(40):
        c = rng.uniform(1, 10, (6, 6))
        assert np.isclose(c[hungarian(c).rows, hungarian(c).cols].sum(), _brute(c, np.sum))
        b = bottleneck(c)
        assert len(b) == 6
        assert np.isclose(c[b.rows, b.cols].max(), _brute(c, np.max))
        assert greedy(c).pairs() == _brute_greedy(c)


def _brute_greedy(c, gate=np.inf):
    """Oracle: scan every free pair for the cheapest one, take it, repeat (O(n⁴), no sorting)."""
    free_r, free_c, out = set(range(c.shape[0])), set(range(c.shape[1])), []
    while True:
        best = None
        for i in free_r:
            for j in free_c:
                if c[i, j] <= gate and np.isfinite(c[i, j]) and (best is None or
                                                                   c[i, j] < c[best]):
                    best = (i, j)
        if best is None:
            return sorted(out)
        out.append(best)
        free_r.discard(best[0])
        free_c.discard(best[1])


def test_greedy_equals_a_brute_force_greedy_oracle():
    rng = np.random.default_rng(8)
    for _ in range(60):
        shape = tuple(rng.integers(1, 8, 2))
        c = rng.uniform(1, 10, shape)
        c[rng.uniform(size=shape) < 0.2] = np.inf
        for gate in (None, 5.0):
            ref = _brute_greedy(c, np.inf if gate is None else gate)
            assert greedy(c, gate=gate).pairs() == ref


def test_gate_leaves_expensive_pairs_unmatched():
    c = np.array([[1.0, 100.0], [100.0, 200.0]])
    for fn in (hungarian, greedy, bottleneck, bim_match,
               lambda x, gate: bim_match(x, gate=gate, increment="paper")):
        assert fn(c, gate=10.0).pairs() == [(0, 0)]
    assert len(hungarian(c)) == 2  # no gate: forced


def test_unequal_counts_and_degenerate_shapes():
    rng = np.random.default_rng(6)
    for shape in [(3, 5), (5, 3), (1, 4), (4, 1), (0, 3), (3, 0)]:
        c = rng.uniform(1, 10, shape)
        for inc in ("auction", "paper"):
            m = bim_match(c, increment=inc)
            assert len(m) == min(shape)
            _valid(m, c)
    c = np.ones((4, 4))  # all ties
    assert len(bim_match(c)) == 4 and len(bim_match(c, increment="paper")) == 4
    c = np.full((3, 3), np.inf)
    assert len(bim_match(c)) == 0 and len(hungarian(c)) == 0


def test_objective_matches_hand_computation():
    c = np.array([[1.0, 2.0, 9.0], [3.0, 4.0, 9.0]])
    m = Matching(np.array([0, 1]), np.array([0, 1]))
    f1, f2, s = objective(c, m)
    assert f1 == pytest.approx(2.5)
    assert f2 == pytest.approx(np.sqrt(1.5**2 + 1.5**2) / 2)
    assert s == pytest.approx(f1 + f2)
    lit = objective(c, m, literal=True)[1]
    assert lit == pytest.approx(np.sqrt(1.5**2 + 1.5**2 + 4 * 2.5**2) / 2)


@pytest.mark.parametrize("bad", [np.array([1.0, 2.0]), np.array([[np.nan, 1.0]]),
                                 np.array([[-1.0]]), np.array([[-np.inf]])])
def test_bad_cost_raises(bad):
    for fn in (bim_match, hungarian, greedy, bottleneck):
        with pytest.raises(InputError):
            fn(bad)


def test_bad_parameters_raise():
    c = np.ones((2, 2))
    for kw in ({"alpha": 0}, {"epsilon": -1}, {"increment": "x"}, {"gate": -1.0},
               {"epsilon": np.nan}):
        with pytest.raises(InputError):
            bim_match(c, **kw)
