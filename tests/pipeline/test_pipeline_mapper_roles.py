"""The roles DPIMapper.step composes, one at a time: track store, AD table, BIM D-ID assignment,
VD updater, and the EC predicates built on pipeline.ec's masks."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.ad_table import ADTable
from pipeline.assignment import Matching
from pipeline.bim_mapping import BIMMapper
from pipeline.ec import IntendedRule, approaching, behind, intended_mask, within
from pipeline.errors import InputError, OutOfOrderError
from pipeline.features import FeatureSet
from pipeline.fusion import VDUpdater
from pipeline.kalman import ConstantVelocity, GaussMarkovBias, KalmanBank
from pipeline.mapper import DPIMapper, MapperConfig
from pipeline.pids import ADPID, VDPID, ObserverState
from pipeline.step_input import validate_step, vd_batch
from pipeline.tracks import Track, TrackStore

GNSS = np.diag([4.0, 4.0, 9.0])


def _store(bias: bool = False) -> TrackStore:
    return TrackStore(KalmanBank(ConstantVelocity(), bias=GaussMarkovBias(100.0) if bias
                                 else None))


def _born(store: TrackStore, xs, t: float) -> np.ndarray:
    x0 = np.array([np.r_[x, 0.0, 0.0, 0.0] for x in xs], float)
    return store.birth(x0, np.broadcast_to(np.eye(6), (len(xs), 6, 6)).copy(), t)


def _columns(store: TrackStore) -> set[int]:
    return {len(store.bank), store.p_ids.size, len(store.d_ids), store.last_vd_t.size,
            store.last_cost.size, store.hits.size}


# -- track store -------------------------------------------------------------------------------
def test_track_store_keeps_every_column_aligned_under_births_and_removals():
    s = _store()
    assert _born(s, [[0, 0, 0], [1, 0, 0], [2, 0, 0]], 1.0).tolist() == [0, 1, 2]
    s.d_ids[1] = "B"
    s.last_cost[1] = 0.5
    s.hits[2] = 7
    assert _born(s, [[3, 0, 0]], 2.0).tolist() == [3]
    assert _columns(s) == {4}
    assert s.p_ids.tolist() == [0, 1, 2, 3] and s.last_vd_t.tolist() == [1.0, 1.0, 1.0, 2.0]
    s.remove(np.array([False, True, True, False]))
    assert _columns(s) == {2}
    assert s.p_ids.tolist() == [1, 2] and s.d_ids == ["B", None]
    assert s.bank.x[:, 0].tolist() == [1.0, 2.0] and s.hits.tolist() == [1, 7]
    assert s.last_cost[0] == 0.5 and np.isnan(s.last_cost[1])
    # P-IDs are never reused after a death
    assert _born(s, [[9, 0, 0]], 3.0).tolist() == [2] and s.p_ids.tolist() == [1, 2, 4]
    assert s.holders() == {"B": 0}


def test_track_store_records_are_copies_and_carry_the_vd_index():
    s = _store(bias=True)
    _born(s, [[0, 0, 0], [5, 0, 0]], 1.0)
    recs = s.records(np.array([-1, 0]))
    assert [type(r) for r in recs] == [Track, Track]
    assert recs[0].vd_index is None and recs[1].vd_index == 0
    assert recs[1].x.shape == (6,) and recs[1].P.shape == (6, 6)  # no bias states
    s.bank.x[1, 0] = 99.0
    assert recs[1].position[0] == 5.0


def test_own_bias_drift_moves_position_and_bias_variance_in_opposite_directions():
    s = _store(bias=True)
    _born(s, [[0, 0, 0]], 0.0)
    P0 = s.bank.P.copy()
    s.drift_own_bias(10.0, np.array([1.0, 1.0, 4.0]), 100.0)
    d = -np.expm1(-2.0 * 10.0 / 100.0) * np.array([1.0, 1.0, 4.0])
    assert np.allclose(np.diagonal(s.bank.P[0, :3, :3] - P0[0, :3, :3]), d)
    assert np.allclose(np.diagonal(s.bank.P[0, 6:, 6:] - P0[0, 6:, 6:]), d)
    assert np.allclose(np.diagonal(s.bank.P[0, :3, 6:]), -d)
    before = s.bank.P.copy()
    s.drift_own_bias(0.0, np.array([1.0, 1.0, 4.0]), 100.0)  # no time, no drift
    assert np.array_equal(s.bank.P, before)


# -- AD table ----------------------------------------------------------------------------------
def _beacon(d: str, t: float, x: float = 0.0, v=None) -> ADPID:
    return ADPID(d, t, np.array([x, 0.0, 0.0]), GNSS, None if v is None else np.asarray(v, float),
                 None if v is None else 0.01 * np.eye(3))


def test_ad_table_drops_beacons_not_newer_than_the_held_one():
    a = ADTable()
    fresh, stale = a.receive([_beacon("A", 1.0), _beacon("B", 1.0), _beacon("A", 1.0),
                              _beacon("A", 0.5), _beacon("A", 2.0, x=3.0)])
    assert [(b.d_id, b.t) for b in fresh] == [("A", 1.0), ("B", 1.0), ("A", 2.0)]
    assert stale == 2
    assert a.latest["A"].t == 2.0 and a.latest["A"].position[0] == 3.0


def test_ad_table_forgets_only_d_ids_silent_for_longer_than_the_silence():
    a = ADTable()
    a.receive([_beacon("A", 0.0), _beacon("B", 5.0)])
    a.forget_silent(10.0, 10.0)  # A silent for exactly 10 s: kept
    assert sorted(a.latest) == ["A", "B"]
    a.forget_silent(10.5, 10.0)
    assert sorted(a.latest) == ["B"] and len(a) == 1
    assert a.batch(10.5, ObserverState(10.5, np.zeros(3)), 100.0).d_ids == ["B"]


def test_ad_table_batch_extrapolates_by_velocity_and_leaves_out_old_or_excluded_entries():
    a = ADTable()
    a.receive([_beacon("A", 1.0, x=10.0, v=[2.0, 0, 0]), _beacon("B", 1.5, x=20.0),
               _beacon("C", 0.0), _beacon("D", 1.9)])
    obs = ObserverState(2.0, np.array([1.0, 0, 0]), np.array([0.5, 0, 0]),
                        position_cov=np.eye(3))
    b = a.batch(2.0, obs, 1.0, excluded=lambda d: d == "D")
    assert b.d_ids == ["A", "B"]  # C is older than 1 s, D excluded
    assert b.position[:, 0].tolist() == [10.0 + 1.0 * 2.0 - 1.0, 20.0 - 1.0]
    var = np.trace(GNSS) / 3
    assert b.position_var[0] == pytest.approx(var + 1.0 * 0.01 + 1.0)
    assert b.position_var[1] == pytest.approx(var + 1.0)  # no velocity: not extrapolated
    assert b.velocity[0, 0] == 1.5 and np.isnan(b.velocity[1, 0])


# -- BIM D-ID assignment -----------------------------------------------------------------------
def _fixed(rows, cols):
    """A matcher that returns the given pairs whatever the cost."""
    return lambda cost, gate=None: Matching(np.array(rows, np.intp), np.array(cols, np.intp))


def test_bim_assign_moves_a_d_id_to_its_new_track_and_restarts_its_bias():
    s = _store(bias=True)
    _born(s, [[0, 0, 0], [5, 0, 0]], 1.0)
    cfg = MapperConfig()
    counters = {"bim_runs": 0, "bim_gated_pairs": 0}
    table = ADTable()
    table.receive([_beacon("A", 1.0), _beacon("B", 1.0, x=5.0)])
    obs = ObserverState(1.0, np.zeros(3))
    vd, _ = vd_batch([VDPID(1.0, position=np.zeros(3), position_cov=np.eye(3)),
                      VDPID(1.0, position=np.array([5.0, 0, 0]), position_cov=np.eye(3))])
    ad = table.batch(1.0, obs, cfg.ad_max_age)
    track_of = np.array([0, 1])
    BIMMapper(cfg, FeatureSet.default(), _fixed([0], [0]), counters).assign(
        s, vd, ad, track_of, table.latest, np.zeros(3))
    assert s.d_ids == ["A", None] and counters["bim_runs"] == 1
    s.bank.P[0, 6:, 6:] = 123.0 * np.eye(3)  # a learnt bias that a new D-ID must discard
    BIMMapper(cfg, FeatureSet.default(), _fixed([1], [0]), counters).assign(
        s, vd, ad, track_of, table.latest, np.array([0.5, 0.5, 0.5]))
    assert s.d_ids == [None, "A"]  # taken from track 0
    assert np.isfinite(s.last_cost[1])
    assert np.allclose(np.diagonal(s.bank.P[1, 6:, 6:]),
                       cfg.gnss_split(table.latest["A"])[0] + 0.5)
    assert np.allclose(s.bank.P[0, 6:, 6:], 123.0 * np.eye(3))  # the old holder is left alone


def test_bim_is_due_only_with_vd_ad_and_fresh_beacons_unless_every_epoch():
    due = BIMMapper(MapperConfig(), FeatureSet.default(), _fixed([], []), {}).due
    assert due(3, 2, True) and not due(3, 2, False) and not due(0, 2, True)
    assert not due(3, 0, True)
    every = BIMMapper(MapperConfig(bim_every_epoch=True), FeatureSet.default(), _fixed([], []),
                      {}).due
    assert every(3, 2, False)


# -- VD updater --------------------------------------------------------------------------------
def test_vd_updater_counts_hits_of_matched_tracks_and_marks_every_seen_track():
    s = _store()
    _born(s, [[0, 0, 0], [50, 0, 0], [100, 0, 0]], 0.0)
    u = VDUpdater(lambda y, R, h, S: Matching(np.array([0]), np.array([1])))
    y = np.array([[50.0, 0, 0], [7.0, 7.0, 7.0]])
    R = np.broadcast_to(np.eye(3), (2, 3, 3)).copy()
    m, track_of = u.associate(s, 0.5, y, R, np.zeros(3), np.zeros((3, 3)))
    assert track_of.tolist() == [1, -1]
    track_of[1] = 2  # as if point 1 had been born on track 2
    u.update(s, 0.5, m, track_of, y, np.zeros(3), R)
    assert s.hits.tolist() == [1, 2, 1]
    assert s.last_vd_t.tolist() == [0.0, 0.5, 0.5]
    assert s.bank.t.tolist() == [0.0, 0.5, 0.0]


# -- input checks ------------------------------------------------------------------------------
def test_validate_step_refuses_before_anything_changes():
    obs = ObserverState(1.0, np.zeros(3))
    with pytest.raises(OutOfOrderError):
        validate_step(1.0, obs, (), (), 2.0, 0.005)
    with pytest.raises(InputError, match="observer"):
        validate_step(1.0, "me", (), (), None, 0.005)
    with pytest.raises(InputError, match="off the step time"):
        validate_step(1.0, obs, [VDPID(1.01, position=np.zeros(3), position_cov=np.eye(3))], (),
                      None, 0.005)
    with pytest.raises(InputError, match="after the step time"):
        validate_step(1.0, obs, (), [_beacon("A", 1.1)], None, 0.005)
    t, vd, b = validate_step(np.float32(1.0), obs, (), iter([_beacon("A", 0.9)]), 1.0, 0.005)
    assert type(t) is float and isinstance(vd, list) and [x.d_id for x in b] == ["A"]


# -- EC predicates: pipeline.ec's rule on one track --------------------------------------------
def test_predicates_agree_with_the_vectorised_rule_and_behind_reads_the_heading():
    rng = np.random.default_rng(2)
    rule = IntendedRule(radius_m=40.0)
    for _ in range(300):
        ps, vs = rng.uniform(-20, 20, 3), rng.normal(0, 8, 3)
        p, v = ps + rng.uniform(-60, 60, 3), rng.normal(0, 12, 3)
        tr = Track(0, "x", 0.0, np.r_[p, v], np.eye(6), np.nan, None, 1)
        o = ObserverState(0.0, ps, vs, float(np.arctan2(vs[1], vs[0])))
        one = (within(rule.radius_m)(tr, o) and behind(rule.half_angle_rad)(tr, o)
               and approaching()(tr, o))
        assert one == bool(intended_mask(ps, vs, p[None], v[None], rule)[0])
    # behind is judged from the observer's heading, not its velocity
    tr = Track(0, "x", 0.0, np.r_[-10.0, 0, 0, 0, 0, 0], np.eye(6), np.nan, None, 1)
    east = ObserverState(0.0, np.zeros(3), np.array([0.0, 5.0, 0]), heading=0.0)
    north = ObserverState(0.0, np.zeros(3), np.array([0.0, 5.0, 0]), heading=np.pi / 2)
    assert behind(np.pi / 4)(tr, east) and not behind(np.pi / 4)(tr, north)


def test_mapper_exposes_the_store_and_table_it_composes():
    m = DPIMapper()
    obs = ObserverState(0.0, np.zeros(3))
    m.step(0.0, obs, [VDPID(0.0, position=np.array([5.0, 0, 0]), position_cov=np.eye(3))],
           [_beacon("A", 0.0, x=5.0)])
    assert m.bank is m.store.bank and m.d_ids is m.store.d_ids and m.ad is m.ad_table.latest
    assert m.p_ids.tolist() == [0] and m._next_id == 1 and m.hits.tolist() == [1]
    assert m.tracks[0].d_id == m.d_ids[0] == "A"


def test_ad_only_lists_the_fresh_beacons_with_velocity_that_no_track_holds():
    """A is seen and mapped, B only heard, C heard without a velocity, D heard too long ago:
    only B is a neighbour the mapper knows by its beacon alone, and A joins it once its track
    is gone."""
    m = DPIMapper()
    age = m.config.ad_max_age
    stale = ADPID("D", -age - 0.5, np.array([0.0, 9.0, 0]), np.eye(3), np.zeros(3))
    m.step(0.0, ObserverState(0.0, np.zeros(3)),
           [VDPID(0.0, position=np.array([5.0, 0, 0]), position_cov=np.eye(3))],
           [stale, _beacon("A", 0.0, x=5.0, v=[0, 0, 0]), _beacon("B", 0.0, x=30.0, v=[1, 0, 0]),
            ADPID("C", 0.0, np.array([0.0, 40.0, 0]), np.eye(3))])
    assert m.tracks[0].d_id == "A"
    assert [b.d_id for b in m.ad_only(0.0)] == ["B"]
    assert m.ad_only(age + 0.01) == []  # B's beacon too old by then
    m.step(5.0, ObserverState(5.0, np.zeros(3)), [], [_beacon("A", 5.0, x=5.0, v=[0, 0, 0])])
    assert not m.tracks and [b.d_id for b in m.ad_only(5.0)] == ["A"]
