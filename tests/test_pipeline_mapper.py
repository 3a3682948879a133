"""DPIMapper end to end on synthetic swarms, and its queries on a hand-built scene."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import mapper as mp
from pipeline.errors import InputError, OutOfOrderError
from pipeline.mapping_study import mapping_study
from pipeline.pids import ADPID, VDPID, ObserverState, PolarMeasurement
from pipeline.synthetic import SwarmConfig, SyntheticSwarm

GNSS = np.diag([4.0, 4.0, 9.0])


def test_maps_a_synthetic_swarm():
    # 20 neighbours, 15 s at 10 Hz. A random D-ID assignment is right with probability 1/20;
    # the floor 0.95 leaves room for the first seconds (a D-ID needs a beacon, 1 Hz, 5 % loss)
    # and the measured 0.99+ (pipeline.mapping_study). Track continuity: a switch per UAV and
    # second (100 per 1000 epochs over 20 UAVs) would mean the association is broken.
    res = mapping_study(lambda: mp.DPIMapper(), SwarmConfig(k=20), n_epochs=150, seed=3)
    assert res["correct"] > 0.95 and res["precision"] > 0.97
    assert res["id_switches_per_1000"] < 100


def test_bim_runs_only_when_beacons_arrive_and_counts_stale_ones():
    swarm = SyntheticSwarm(SwarmConfig(k=3, beacon_loss=0.0), np.random.default_rng(0))
    m = mp.DPIMapper()
    with_beacons = 0
    for _ in range(25):
        ep = swarm.step()
        m.step(ep.t, ep.observer, ep.vd_pids, ep.beacons)
        with_beacons += bool(ep.beacons) and bool(ep.vd_pids)
    assert m.counters["bim_runs"] == with_beacons
    b = ep.beacons[0] if ep.beacons else next(iter(m.ad.values()))
    old = ADPID(b.d_id, b.t - 0.5, b.position, b.position_cov)
    m.step(ep.t + 0.1, ep.observer, [], [old])
    assert m.counters["stale_beacons"] == 1


def _scene():
    """Observer at the origin heading east (+x), 2 m/s. Neighbours (world ENU):
    A 20 m behind, flying east at 6 m/s (behind, approaching, near);
    B 20 m ahead, flying east at 6 m/s (ahead, receding);
    C 100 m behind, flying west (behind, receding, far)."""
    obs = ObserverState(0.0, np.zeros(3), np.array([2.0, 0, 0]), heading=0.0)
    truth = {"A": (np.array([-20.0, 0, 1]), np.array([6.0, 0, 0]), "quad", "black"),
             "B": (np.array([20.0, 1, 0]), np.array([6.0, 0, 0]), "hex", "white"),
             "C": (np.array([-100.0, 5, 2]), np.array([-5.0, 0, 0]), "quad", "red")}
    return obs, truth


def _epoch(t, obs0, truth, with_beacons):
    o = ObserverState(t, obs0.position + t * obs0.velocity, obs0.velocity, obs0.heading)
    vd, bc, names = [], [], []
    for name, (p, v, wing, col) in truth.items():
        rel = p + t * v - o.position
        r = np.linalg.norm(rel)
        vd.append(VDPID(t, polar=PolarMeasurement(r, np.arctan2(rel[1], rel[0]),
                                                  np.arcsin(rel[2] / r), 0.05 * r, 0.005, 0.005),
                        wing_type=wing, colour=col))
        names.append(name)
        if with_beacons:
            bc.append(ADPID(name, t, p + t * v, GNSS, v, 0.01 * np.eye(3), wing, col))
    return o, vd, bc, names


def test_queries_on_a_known_scene():
    obs0, truth = _scene()
    m = mp.DPIMapper()
    for n in range(12):
        t = 0.1 * n
        o, vd, bc, names = _epoch(t, obs0, truth, with_beacons=n % 5 == 0)
        tracks = m.step(t, o, vd, bc)
    assert len(tracks) == 3
    for tr in tracks:
        assert tr.d_id == names[tr.vd_index]
        assert m.p_id_of(tr.d_id) == tr.p_id and m.d_id_of(tr.p_id) == tr.d_id
        assert np.isfinite(tr.last_match_cost) and tr.last_match_cost >= 1.0
    assert m.p_id_of("nobody") is None and m.d_id_of(10**6) is None
    sel = m.select(mp.all_of(mp.behind(), mp.approaching(), mp.within(30.0)))
    assert sel == ["A"]
    assert sorted(m.select(mp.behind())) == ["A", "C"]
    assert sorted(m.select(mp.within(30.0))) == ["A", "B"]
    assert sorted(m.select(mp.approaching())) == ["A"]


def test_births_deaths_and_time_errors():
    obs0, truth = _scene()
    m = mp.DPIMapper(deleter=mp.Deleter(max_coast=0.25))
    o, vd, bc, _ = _epoch(0.0, obs0, truth, True)
    m.step(0.0, o, vd, bc)
    assert m.counters["births"] == 3
    for n in range(1, 5):  # C no longer seen
        t = 0.1 * n
        o, vd, _, _names = _epoch(t, obs0, {k: truth[k] for k in "AB"}, False)
        tracks = m.step(t, o, vd, [])
    assert m.counters["deaths"] == 1 and len(tracks) == 2
    assert m.p_id_of("C") is None
    with pytest.raises(OutOfOrderError):
        m.step(0.1, o, vd, [])
    with pytest.raises(InputError, match="observer"):
        m.step(0.6, np.zeros(3), vd, [])
    future = ADPID("A", 5.0, np.zeros(3), GNSS)
    with pytest.raises(InputError):
        m.step(0.5, o, [], [future])


def test_bad_records_and_predicates():
    with pytest.raises(InputError):
        VDPID(0.0)  # neither polar nor position
    with pytest.raises(InputError):
        PolarMeasurement(10.0, 0, 0, -1.0, 0.1, 0.1)
    with pytest.raises(InputError):
        VDPID(0.0, position=np.zeros(3), position_cov=-np.eye(3))
    with pytest.raises(InputError):
        ADPID("x", 0.0, np.zeros(2), GNSS)
    with pytest.raises(InputError):
        VDPID(0.0, position=np.zeros(3), position_cov=np.eye(3), colour_confidence=1.5)
    with pytest.raises(InputError):
        mp.within(-1.0)
    with pytest.raises(InputError):
        mp.behind(0.0)
    with pytest.raises(InputError):
        mp.MapperConfig(bim_input="x")
    with pytest.raises(InputError):
        mp.DPIMapper(associator="nearest")


def test_track_records_are_snapshots_and_empty_steps_work():
    obs0, truth = _scene()
    m = mp.DPIMapper()
    assert m.select(mp.within(10.0)) == []
    o, vd, bc, _ = _epoch(0.0, obs0, truth, True)
    first = m.step(0.0, o, vd, bc)
    x0 = first[0].x.copy()
    o, vd, bc, _ = _epoch(0.1, obs0, truth, False)
    m.step(0.1, o, vd, bc)
    np.testing.assert_array_equal(first[0].x, x0)
    assert len(m.step(0.2, o, [], [])) == 3  # nothing seen: tracks coast


def test_mapping_table_rows():
    from pipeline.mapping_study import mapping_table

    rows = mapping_table(k_values=(3,), n_epochs=30, matchers=("bim-auction", "greedy"),
                         bim_inputs=("track",))
    assert [(r["matcher"], r["association"]) for r in rows] == [
        ("bim-auction", "mahalanobis"), ("greedy", "mahalanobis"), ("bim-auction", "cosine")]
    assert all(0 <= r["correct"] <= 1 for r in rows)
