"""The EC study's cheaper event loop, PHY kernels and batched mapper step change no answer:
every metrics row of the golden runs (``data/study_golden.json``, written by the code of commit
c9398c7, see ``golden_runs.py``; the feedback and feedback_rssi rows rewritten when they came to
select by P(intended)) comes out bit for bit, and the batched step of many mappers leaves every
mapper exactly where its own steps leave it."""

import json
from pathlib import Path

import numpy as np
import pytest
from golden_runs import CASES, rows_of, study_config

import testbed.swarm.methods as methods
from pipeline.imm import IMMBank
from pipeline.kalman import GaussMarkovBias
from pipeline.merged_bank import MergedBanks
from testbed.swarm.simulation import MethodSim
from testbed.swarm.study import make_swarm, run_seed

GOLDEN = json.loads((Path(__file__).parent / "data" / "study_golden.json").read_text())


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_every_row_of_the_golden_runs_is_reproduced_exactly(case):
    assert rows_of(case) == GOLDEN[case[0]]


def _sequential(mappers, inputs):
    """The reference: each mapper's own step, one after the other."""
    return [m.step(*a) for m, a in zip(mappers, inputs, strict=True)]


def test_batched_mapper_step_leaves_every_mapper_as_its_own_steps_do(monkeypatch):
    cfg = study_config(dict(uavs=30, max_speed=60.0, duration_s=1.0, methods=("dpi",)))
    swarm = make_swarm(cfg, run_seed(11, 30, 60.0, 0))
    batched = MethodSim(cfg, swarm, "dpi")
    row_b = batched.run()
    monkeypatch.setattr(methods, "step_many", _sequential)
    reference = MethodSim(cfg, swarm, "dpi")
    row_r = reference.run()
    assert json.dumps(row_b, default=str) == json.dumps(row_r, default=str)
    stepped = 0
    for mb, mr in zip(batched.strategy.mappers, reference.strategy.mappers, strict=True):
        bb, br = mb.store.bank, mr.store.bank
        assert np.array_equal(bb.inner.x, br.inner.x) and np.array_equal(bb.inner.P, br.inner.P)
        assert np.array_equal(bb.mu, br.mu) and np.array_equal(bb.t, br.t)
        assert mb.store.d_ids == mr.store.d_ids and mb.counters == mr.counters
        assert (bb.late, bb.rejected) == (br.late, br.rejected)
        stepped += len(mb.tracks) > 0
    assert stepped > 10  # most observers hold tracks: the comparison covers real work


def _bank(rng, n, t0):
    b = IMMBank(bias=GaussMarkovBias(300.0), max_lag=1.0)
    A = rng.standard_normal((n, 6, 6))
    b.add(rng.normal(0, 50, (n, 6)), A @ A.transpose(0, 2, 1) + np.eye(6),
          t0 + rng.uniform(-0.2, 0.0, n), bias_var=rng.uniform(1, 9, (n, 3)))
    b.mu = rng.dirichlet([1, 1], n)
    return b


def test_merged_banks_give_each_row_what_its_own_bank_gives():
    rng = np.random.default_rng(4)
    sizes = (1, 7, 3, 12)
    banks = [_bank(rng, n, 5.0) for n in sizes]
    copies = [_bank(np.random.default_rng(4), 0, 0) for _ in sizes]
    for b, c in zip(banks, copies, strict=True):
        c.inner.__dict__.update({k: np.copy(v) if isinstance(v, np.ndarray) else v
                                 for k, v in b.inner.__dict__.items()})
        c.mu = b.mu.copy()
    merged = MergedBanks(banks)
    x, P = merged.bank.predicted(merged.rows([np.arange(n) for n in sizes]), 5.1)
    for b, xk, Pk in zip(banks, merged.split(x, sizes), merged.split(P, sizes), strict=True):
        xo, Po = b.predicted(np.arange(len(b)), 5.1)
        assert np.array_equal(xo, xk) and np.array_equal(Po, Pk)
    # a gated, partly out-of-sequence update (beacon times up to 0.5 s behind, one 2 s: dropped)
    idx = [np.array([0]), np.array([1, 1, 4]), np.array([2]), np.array([0, 11])]
    t = [np.array([4.5]), np.array([5.0, 5.05, 3.0]), np.array([5.02]), np.array([5.0, 4.9])]
    z = [rng.normal(0, 50, (len(i), 3)) for i in idx]
    R = [np.repeat(np.eye(3)[None] * 4.0, len(i), axis=0) for i in idx]
    H = np.hstack([np.eye(3), np.zeros((3, 3)), np.eye(3)])
    _, g = merged.bank.update_gated(merged.rows(idx), np.concatenate(t), np.concatenate(z),
                                    np.concatenate(R), H, 16.27, check=False)
    merged.scatter()
    for k, c in enumerate(copies):
        _, gk = c.update_gated(idx[k], t[k], z[k], R[k], H, 16.27, check=False)
        b = banks[k]
        assert np.array_equal(b.inner.x, c.inner.x) and np.array_equal(b.inner.P, c.inner.P)
        assert np.array_equal(b.mu, c.mu) and (b.late, b.rejected) == (c.late, c.rejected)
        assert np.array_equal(merged.split(g, [len(i) for i in idx])[k], gk)
    assert sum(b.rejected for b in banks) == 1 and sum(b.late for b in banks) >= 1


def test_batched_step_refuses_inputs_that_do_not_pair_with_the_mappers():
    from pipeline.errors import InputError
    from pipeline.mapper import DPIMapper
    from pipeline.mapper_many import step_many

    with pytest.raises(InputError, match="2 mappers but 1 inputs"):
        step_many([DPIMapper(), DPIMapper()], [(0.0, None, (), ())])
