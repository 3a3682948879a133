"""Births of many track stores at once (their banks' rows checked and built once, then each
bank's appended) leave every store and bank exactly as one birth per store does, for IMM and
single-model banks with and without a bias state; bad rows and mixed banks are refused by
name before any store changes."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.imm import IMMBank, IMMModes
from pipeline.kalman import GaussMarkovBias, KalmanBank
from pipeline.tracks import TrackStore

_ROWS = ("x", "P", "t", "bias_var", "q_scale", "colour_var", "colour_tau")


def _make(kind: str):
    bias = GaussMarkovBias(300.0)
    return {"imm": lambda: IMMBank(IMMModes((0.5, 4.0, 9.0), (5.0, 1.0, 2.0)), bias=bias),
            "imm_plain": lambda: IMMBank(IMMModes()),
            "kalman": lambda: KalmanBank(bias=bias),
            "kalman_plain": lambda: KalmanBank()}[kind]()


def _births(rng, k):
    x0 = rng.normal(0, 50, (k, 6))
    A = rng.standard_normal((k, 6, 6))
    return x0, A @ A.transpose(0, 2, 1) + np.eye(6)


def _stores(kind, seed, n=7):
    """``n`` stores holding a few tracks each, and per store the births of one step."""
    rng = np.random.default_rng(seed)
    stores = []
    for _ in range(n):
        s = TrackStore(_make(kind))
        for _ in range(int(rng.integers(0, 3))):
            s.birth(*_births(rng, int(rng.integers(1, 4))), float(rng.uniform(0, 5)))
        stores.append(s)
    born = [(*_births(rng, int(rng.integers(1, 5))), float(rng.uniform(5, 6))) for _ in stores]
    return stores, born


def _state(s: TrackStore) -> str:
    """Every column of the store and its bank, as text (NaN equal to NaN, bit for bit)."""
    inner = getattr(s.bank, "inner", s.bank)
    out = [getattr(inner, a).tolist() for a in _ROWS]
    out += [getattr(s.bank, "mu", np.zeros(0)).tolist(), s.p_ids.tolist(), s.d_ids,
            s.last_vd_t.tolist(), s.last_cost.tolist(), s.hits.tolist(), s.vd_nis.tolist(),
            s.next_id]
    return repr(out)


@pytest.mark.parametrize("kind", ["imm", "imm_plain", "kalman", "kalman_plain"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_births_at_once_equal_one_birth_per_store(kind, seed):
    ref, born = _stores(kind, seed)
    new, _ = _stores(kind, seed)
    want = [s.birth(x0, P0, t) for s, (x0, P0, t) in zip(ref, born, strict=True)]
    got = TrackStore.birth_many(new, [b[0] for b in born], [b[1] for b in born],
                                [b[2] for b in born])
    assert [r.tolist() for r in got] == [r.tolist() for r in want]
    assert [_state(s) for s in new] == [_state(s) for s in ref]
    assert sum(len(s) for s in new) > sum(len(b[0]) for b in born)  # older rows kept too


def test_a_bad_row_changes_no_store():
    stores, born = _stores("imm", 3)
    before = [_state(s) for s in stores]
    P0s = [b[1].copy() for b in born]
    P0s[-1][0, 0, 0] = -1.0  # the last store's first birth: a negative variance
    with pytest.raises(InputError, match="P0"):
        TrackStore.birth_many(stores, [b[0] for b in born], P0s, [b[2] for b in born])
    assert [_state(s) for s in stores] == before


def test_mixed_banks_and_bad_counts_are_refused():
    a, b = TrackStore(_make("imm")), TrackStore(_make("imm_plain"))
    x0, P0 = _births(np.random.default_rng(0), 2)
    with pytest.raises(InputError, match="alike"):
        TrackStore.birth_many([a, b], [x0[:1], x0[1:]], [P0[:1], P0[1:]], [1.0, 1.0])
    with pytest.raises(InputError, match="counts"):
        KalmanBank.add_many([KalmanBank()], [3], x0, P0, np.zeros(2))
    with pytest.raises(InputError, match="stores"):
        TrackStore.birth_many([a], [x0, x0], [P0], [1.0])
