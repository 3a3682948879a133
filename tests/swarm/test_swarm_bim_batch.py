"""The batched BIM stage of the swarm's mappers (pipeline.bim_batch) gives every mapper the
cost matrix its own BIMMapper computes, bit for bit; mappers it does not cover (full
covariances) take the per-mapper path, which still leaves them as their own steps do."""

import dataclasses
import json

import numpy as np
import pytest
from golden_runs import study_config

import testbed.swarm.methods as methods
from pipeline import bim_batch
from pipeline.bim_batch import _pairwise_sum
from pipeline.bim_mapping import BIMMapper
from pipeline.features import ADBatch, FeatureSet, VDBatch
from pipeline.mapper import DPIMapper
from pipeline.mapper_config import MapperConfig
from pipeline.step_input import convert_vd, convert_vd_many
from testbed.swarm.simulation import MethodSim
from testbed.swarm.study import make_swarm, run_seed

WINGS = ("quad", "hex", "fixed", None)
COLOURS = ("black", "white", "grey", "red", None)


def _vd(rng, k):
    vel = rng.normal(0, 5, (k, 3))
    vel[rng.random(k) < 0.3] = np.nan  # rows without a velocity
    return VDBatch(rng.normal(0, 40, (k, 3)), rng.uniform(0.5, 30, k), vel,
                   rng.uniform(0, 4, k), [WINGS[i] for i in rng.integers(0, 4, k)],
                   rng.uniform(0.5, 1, k), [COLOURS[i] for i in rng.integers(0, 5, k)],
                   rng.uniform(0.5, 1, k))


def _ad(rng, n):
    vel = rng.normal(0, 5, (n, 3))
    vel[rng.random(n) < 0.2] = np.nan
    return ADBatch(rng.normal(0, 40, (n, 3)), rng.uniform(5, 30, n), vel, rng.uniform(0, 1, n),
                   [WINGS[i] for i in rng.integers(0, 3, n)],
                   [COLOURS[i] for i in rng.integers(0, 4, n)], [f"d{i}" for i in range(n)])


def _fields(b):
    return {"position": b.position, "position_var": b.position_var, "velocity": b.velocity,
            "velocity_var": b.velocity_var}


@pytest.mark.parametrize("gate,rule", [(None, "paper"), (0.99, "paper"), (0.999, "distinct")])
def test_batched_costs_are_each_mappers_own_bit_for_bit(gate, rule):
    rng = np.random.default_rng(7)
    cfg = MapperConfig(bim_position_gate=gate, weight_rule=rule)
    vds = [_vd(rng, int(k)) for k in rng.integers(1, 40, 25)]  # some past numpy's 8-blocks
    ads = [_ad(rng, int(n)) for n in rng.integers(1, 30, 25)]
    bims = [BIMMapper(cfg, FeatureSet.default(), None, {"bim_gated_pairs": 0})
            for _ in vds]
    got = bim_batch.costs(bims, [_fields(v) for v in vds], vds,
                          [dict(_fields(a), wing=a.wing, colour=a.colour) for a in ads])
    for b, v, a, (cost, n_gated) in zip(bims, vds, ads, got, strict=True):
        want = b.cost(v, a)
        assert np.array_equal(cost, want)
        assert n_gated == b.counters["bim_gated_pairs"]
    assert gate is None or sum(g for _, g in got) > 0


def test_compiled_sum_is_numpys():
    rng = np.random.default_rng(1)
    for n in (*range(0, 40), 127, 128, 129, 300, 1031, 5000):
        a = rng.random(n + 2) * 10.0 ** rng.uniform(-8, 8, n + 2)
        assert _pairwise_sum(a, 2, n) == a[2:].sum()


def test_batched_vd_conversion_is_each_lists_own():
    cfg = study_config(dict(uavs=12, max_speed=20.0, duration_s=0.5, methods=("dpi",)))
    swarm = make_swarm(cfg, run_seed(2, 12, 20.0, 0))
    sim = MethodSim(cfg, swarm, "dpi")
    P, V = sim.paths.positions(1.0), sim.paths.velocities(1.0)
    det = sim.strategy.sensing.sense(1.0, P, V, np.random.default_rng(3))
    for (vd, R), pids in zip(convert_vd_many(det.pids, "mucm"), det.pids, strict=True):
        vd0, R0, _, _, _ = convert_vd(pids, 1.0, "mucm", None)
        assert np.array_equal(R, R0) and np.array_equal(vd.position, vd0.position)
        assert np.array_equal(vd.position_var, vd0.position_var)
        assert vd.wing == vd0.wing and np.array_equal(vd.wing_conf, vd0.wing_conf)


def _sequential(mappers, inputs):
    return [m.step(*a) for m, a in zip(mappers, inputs, strict=True)]


def test_full_covariance_mappers_take_the_per_mapper_path(monkeypatch):
    assert bim_batch.batchable(DPIMapper(MapperConfig()))
    assert not bim_batch.batchable(DPIMapper(MapperConfig(bim_covariance="full")))
    base = study_config(dict(uavs=20, max_speed=40.0, duration_s=0.5, methods=("dpi",)))
    cfg = dataclasses.replace(base, mapper=dataclasses.replace(base.mapper,
                                                               bim_covariance="full"))
    swarm = make_swarm(cfg, run_seed(4, 20, 40.0, 0))
    calls = []
    real = bim_batch.costs
    monkeypatch.setattr(bim_batch, "costs", lambda *a: calls.append(1) or real(*a))
    row_b = MethodSim(cfg, swarm, "dpi").run()
    assert not calls  # never batched
    monkeypatch.setattr(methods, "step_many", _sequential)
    row_r = MethodSim(cfg, swarm, "dpi").run()
    assert json.dumps(row_b, default=str) == json.dumps(row_r, default=str)
    assert row_b["mapping_accuracy"] == row_b["mapping_accuracy"]  # BIM ran (not NaN)
