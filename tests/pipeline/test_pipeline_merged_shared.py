"""A merge whose rows are shared with its banks (one merge for a whole step's calls): a bias
reset made on a bank is seen by the merged calls after it, and merged calls on some banks'
rows leave every bank, the others included, exactly as its own calls do."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.imm import IMMBank
from pipeline.kalman import GaussMarkovBias
from pipeline.merged_bank import _INNER_ROWS, MergedBanks

H = np.hstack([np.eye(3), np.zeros((3, 3)), np.eye(3)])


def _banks(seed: int, sizes) -> list[IMMBank]:
    rng = np.random.default_rng(seed)
    out = []
    for n in sizes:
        b = IMMBank(bias=GaussMarkovBias(300.0), max_lag=1.0)
        A = rng.standard_normal((n, 6, 6))
        b.add(rng.normal(0, 50, (n, 6)), A @ A.transpose(0, 2, 1) + np.eye(6),
              5.0 + rng.uniform(-0.2, 0.0, n), bias_var=rng.uniform(1, 9, (n, 3)))
        b.mu = rng.dirichlet([1, 1], n)
        out.append(b)
    return out


def _state(b: IMMBank) -> str:
    return repr([getattr(b.inner, a).tolist() for a in _INNER_ROWS]
                + [b.mu.tolist(), b.late, b.rejected])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shared_merge_serves_a_steps_calls_as_each_bank_does(seed):
    sizes = (3, 0, 6, 1, 9)
    ref, new = _banks(seed, sizes), _banks(seed, sizes)
    rng = np.random.default_rng(seed + 50)
    merged = MergedBanks.shared(new)
    # a bias reset on two banks (as BIM does on a bank between merged calls)
    for k, rows in ((0, np.array([1])), (4, np.array([0, 5]))):
        bv = rng.uniform(1, 4, (rows.size, 3))
        ref[k].reset_bias(rows, bv)
        new[k].reset_bias(rows, bv)
    # an update of some banks' rows, then every row advanced
    ks = [2, 4, 0]
    idx = [np.array([0, 5]), np.array([2]), np.array([2])]
    t = [np.full(2, 5.1), np.full(1, 5.05), np.full(1, 5.1)]
    z = [rng.normal(0, 50, (len(i), 3)) for i in idx]
    R = [np.repeat(np.eye(3)[None] * 4.0, len(i), axis=0) for i in idx]
    merged.bank.update(merged.rows_of(ks, idx), np.concatenate(t), np.concatenate(z),
                       np.concatenate(R), H, check=False)
    merged.scatter()
    for q, k in enumerate(ks):
        ref[k].update(idx[q], t[q], z[q], R[q], H, check=False)
    every = list(range(len(sizes)))
    merged.bank.predict_to(merged.rows_of(every, [np.arange(n) for n in sizes]),
                           np.full(sum(sizes), 5.3))
    merged.scatter()
    for b, n in zip(ref, sizes, strict=True):
        b.predict_to(np.arange(n), 5.3)
    assert [_state(b) for b in new] == [_state(b) for b in ref]
    # and the merge still sees the banks: its prediction is each bank's own
    x, P = merged.bank.predicted(merged.rows_of([4], [np.arange(9)]), 5.4)
    xo, Po = ref[4].predicted(np.arange(9), 5.4)
    assert np.array_equal(x, xo) and np.array_equal(P, Po)


def test_settle_books_the_counts_and_remakes_views_only_when_an_array_was_replaced():
    banks = _banks(3, (2, 4))
    merged = MergedBanks.shared(banks)
    x_view = banks[1].inner.x
    # a late measurement on bank 1 (row 0 at 5.0 - 0.2 at most; 4.5 is late, within the lag)
    merged.bank.update(merged.rows_of([1], [np.array([0])]), np.array([4.5]),
                       np.zeros((1, 3)), np.eye(3)[None] * 4.0, H, check=False)
    merged.settle()
    assert (banks[0].late, banks[1].late) == (0, 1)
    assert banks[1].inner.x is x_view and np.shares_memory(x_view, merged.bank.inner.x)
    merged.bank.inner.x = merged.bank.inner.x.copy()  # a call that replaced an array
    merged.settle()
    assert banks[1].inner.x is not x_view
    assert np.shares_memory(banks[1].inner.x, merged.bank.inner.x)
