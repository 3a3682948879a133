"""DPIMapper end to end on synthetic swarms, and its queries on a hand-built scene."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import mapper as mp
from pipeline.errors import InputError, OutOfOrderError
from pipeline.pids import ADPID, VDPID, ObserverState, PolarMeasurement
from testbed.experiments.synthetic_swarm import SwarmConfig, SyntheticSwarm

GNSS = np.diag([4.0, 4.0, 9.0])


# Floors of the mapping accuracy, K = 20, 150 epochs (15 s at 10 Hz, 130 scored), seed 3, one
# per matcher/associator: ``correct`` measured (testbed.experiments.mapping_study, this commit)
# minus 3
# binomial standard errors sqrt(p(1 − p)/n_eff); n_eff = 20 UAVs × 13 s = 260, because a
# wrong mapping persists until that UAV's next beacon (1 Hz), so detections within a second
# are not independent. Switch counts: the 99.73 % (3σ) upper confidence limit of a Poisson
# mean given the measured count, chi2.ppf(0.9973, 2(n + 1)) / 2.
MEASURED = {  # (matcher, association): (correct, ID switches, D-ID switches) over 130 epochs
    ("bim-auction", "mahalanobis"): (0.9838, 0, 2),
    ("bim-paper", "mahalanobis"): (0.9838, 0, 2),
    ("hungarian", "mahalanobis"): (0.9838, 0, 2),
    ("greedy", "mahalanobis"): (0.9838, 0, 2),
    ("bim-auction", "cosine"): (0.9777, 28, 30),
}


def _poisson_upper(n: int) -> float:
    from scipy.stats import chi2

    return float(chi2.ppf(0.9973, 2 * (n + 1)) / 2)


@pytest.mark.slow
def test_maps_a_synthetic_swarm_every_matcher_above_its_floor():
    from testbed.experiments.mapping_study import mapping_table

    # seed + K = 3: the swarm of the measurement above
    rows = mapping_table(k_values=(20,), n_epochs=150, seed=3 - 20, bim_inputs=("track",))
    assert len(rows) == len(MEASURED)
    for r in rows:
        p, n_sw, n_dsw = MEASURED[(r["matcher"], r["association"])]
        floor = p - 3 * np.sqrt(p * (1 - p) / 260)
        assert r["correct"] >= floor, (r, floor)
        assert r["precision"] >= floor, (r, floor)
        assert r["id_switches_per_1000"] * 0.13 <= _poisson_upper(n_sw), r
        assert r["d_id_switches_per_1000"] * 0.13 <= _poisson_upper(n_dsw), r


def _run_scored(observer_gnss: bool, seed: int, n: int = 400, k: int = 20):
    """Switch counts and per-UAV mean NEES (position, correctly mapped tracks) on a swarm.
    NEES truth: the true position in the frame of the observer's fix, p + b_o (what the
    mapper estimates, module docstring of pipeline.mapper; b_o = 0 without observer GNSS)."""
    sc = SwarmConfig(k=k, observer_gnss=observer_gnss)
    sw = SyntheticSwarm(sc, np.random.default_rng(seed))
    # one CV model: its σ_a = 2 m/s² matches the swarm's acceleration-limited steering (≤ 3 m/s²),
    # so NEES tests the own-GNSS accounting alone (the IMM's manoeuvre mode is conservative here)
    m = mp.DPIMapper(mp.MapperConfig(gnss_tau=sc.gnss_tau, imm=None))
    last_p, last_d, per = {}, {}, {}
    sw_n = dsw_n = 0
    for e in range(n):
        ep = sw.step()
        tracks = m.step(ep.t, ep.observer, ep.vd_pids, ep.beacons)
        if e < 20:
            continue
        row = {d: i for i, d in enumerate(ep.d_ids)}
        b_o = sw.bias[0] if observer_gnss else 0.0
        for tr in tracks:
            if tr.vd_index is None:
                continue
            true = ep.vd_truth[tr.vd_index]
            sw_n += true in last_p and last_p[true] != tr.p_id
            dsw_n += true in last_d and last_d[true] != tr.d_id
            last_p[true], last_d[true] = tr.p_id, tr.d_id
            if tr.d_id == true and e >= 100:
                err = tr.position - ep.truth[row[true], :3] - b_o
                per.setdefault(true, []).append(err @ np.linalg.solve(tr.P[:3, :3], err))
    means = np.array([np.mean(v) for v in per.values()])
    return sw_n, dsw_n, means


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 4])
def test_observer_gnss_error_keeps_tracks_and_consistent_covariances(seed):
    """Own GNSS error (Gauss–Markov bias 2/2/3 m, τ 100 s, + white 1 m, reported in
    ObserverState.position_cov with its split). Before the fix: 1993 ID and 758 D-ID switches
    per 1000 epochs, NEES 74. Switches: accounted for, the own error must not add switches
    beyond Poisson noise: the count must stay within the 3σ upper limit of a Poisson mean given
    the count of the same swarm with an exact own position. NEES: for a consistent filter each
    track's time-averaged position NEES has mean 3; the UAVs are independent units here (the
    shared own bias is in the truth, the shared white part is small), so the mean over UAVs
    must lie within 3 standard errors (their spread / √K) of 3, with a standard error < 0.5
    (else the test has no power)."""
    base_sw, base_dsw, _ = _run_scored(False, seed)
    n_sw, n_dsw, nees = _run_scored(True, seed)
    assert n_sw <= _poisson_upper(base_sw), (n_sw, base_sw)
    assert n_dsw <= _poisson_upper(base_dsw), (n_dsw, base_dsw)
    se = nees.std(ddof=1) / np.sqrt(nees.size)
    assert nees.size >= 15 and se < 0.5
    assert abs(nees.mean() - 3.0) <= 3 * se, (nees.mean(), se)


@pytest.mark.slow
def test_gauss_markov_beacon_bias_gives_consistent_nees():
    """Exact own position, beacons with the swarm's Gauss–Markov bias (σ 2/2/3 m, τ 100 s) +
    white 1 m: the mapper's bias states make the per-UAV mean position NEES consistent with 3
    (same criterion and standard error as above; the old mapper, fusing them as white,
    measured 5.1 on seed 3 over 1000 epochs)."""
    _, _, nees = _run_scored(False, 5)
    se = nees.std(ddof=1) / np.sqrt(nees.size)
    assert nees.size >= 15 and se < 0.5
    assert abs(nees.mean() - 3.0) <= 3 * se, (nees.mean(), se)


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
    from testbed.experiments.mapping_study import mapping_table

    rows = mapping_table(k_values=(3,), n_epochs=30, matchers=("bim-auction", "greedy"),
                         bim_inputs=("track",))
    assert [(r["matcher"], r["association"]) for r in rows] == [
        ("bim-auction", "mahalanobis"), ("greedy", "mahalanobis"), ("bim-auction", "cosine")]
    # row plumbing only (the accuracy floors are in test_maps_a_synthetic_swarm_every_...):
    # every row has the scores mapping_study returns
    assert all({"correct", "precision", "id_switches_per_1000", "d_id_switches_per_1000",
                "ms_per_epoch"} <= r.keys() for r in rows)


def test_late_beacons_of_tracks_born_this_epoch_are_fused_and_counted():
    # First epoch at t = 0.1: every track is born at 0.1 (bank time 0.1) and its beacon is
    # from t = 0.05 — older than the state. It must be fused (retrodicted) and counted, not
    # dropped: the fused track is pulled towards the beacon's (precise, 0.1 m) position.
    obs0, truth = _scene()
    m = mp.DPIMapper()
    o, vd, _, _ = _epoch(0.1, obs0, truth, False)
    precise = 0.01 * np.eye(3)
    bc = [ADPID(n, 0.05, p + 0.05 * v, precise, v, 0.01 * np.eye(3), w, c)
          for n, (p, v, w, c) in truth.items()]
    tracks = m.step(0.1, o, vd, bc)
    assert m.counters["late_beacons"] == 3 and m.counters["late_beacons_dropped"] == 0
    for tr in tracks:
        p, v = truth[tr.d_id][:2]
        vd_only = mp.DPIMapper().step(0.1, o, [vd[tr.vd_index]])[0]
        true_now = p + 0.1 * v
        assert np.linalg.norm(tr.position - true_now) < np.linalg.norm(
            vd_only.position - true_now)
        assert np.trace(tr.P[:3, :3]) < np.trace(vd_only.P[:3, :3])
    # a beacon older than beacon_max_lag (1 s) than its track (at 1.9 s) is dropped, counted
    for t in (0.9, 1.9):
        o2, vd2, _, _ = _epoch(t, obs0, truth, False)
        m.step(t, o2, vd2, [])
    old = ADPID("A", 0.5, truth["A"][0] + 0.5 * truth["A"][1], precise)
    m.step(1.9, o2, vd2, [old])
    assert m.counters["late_beacons_dropped"] == 1


def test_vd_time_stamps_are_checked_and_new_records_validated():
    obs0, truth = _scene()
    m = mp.DPIMapper()
    o, vd, bc, _ = _epoch(0.0, obs0, truth, True)
    off = VDPID(0.1, polar=vd[0].polar)
    with pytest.raises(InputError, match="vd_time_tolerance"):
        m.step(0.0, o, [off], bc)
    assert m.t is None and len(m.bank) == 0  # no state change
    m.step(0.0, o, [VDPID(0.004, polar=vd[0].polar)], bc)  # inside the 5 ms tolerance
    with pytest.raises(InputError, match="semi-definite"):
        ObserverState(0.0, np.zeros(3), position_cov=np.array([[1.0, 2, 0], [2, 1, 0],
                                                                [0, 0, 1]]))
    with pytest.raises(InputError, match="both"):
        ADPID("x", 0.0, np.zeros(3), GNSS, bias_sigma=np.ones(3))
    with pytest.raises(InputError, match="bias_sigma"):
        ADPID("x", 0.0, np.zeros(3), GNSS, bias_sigma=-np.ones(3), white_sigma=np.ones(3))
    with pytest.raises(InputError):
        mp.MapperConfig(gnss_tau=0.0)
    with pytest.raises(InputError):
        mp.MapperConfig(gnss_bias_sigma=(1.0, 1.0))


def test_gnss_split_follows_the_config_ratio_or_the_record():
    c = mp.MapperConfig()
    cov = np.diag([1.5**2 + 0.3**2, 1.5**2 + 0.3**2, 3.0**2 + 0.5**2])  # the default receiver
    b = ADPID("x", 0.0, np.zeros(3), cov)
    bias_var, white = c.gnss_split(b)
    np.testing.assert_allclose(bias_var, [2.25, 2.25, 9.0])
    np.testing.assert_allclose(white, np.diag([0.09, 0.09, 0.25]))
    own = ADPID("x", 0.0, np.zeros(3), cov, bias_sigma=np.array([1.0, 1, 2]),
                white_sigma=np.array([0.5, 0.5, 0.5]))
    bias_var, white = c.gnss_split(own)
    np.testing.assert_allclose(bias_var, [1.0, 1.0, 4.0])
    np.testing.assert_allclose(white, 0.25 * np.eye(3))
    off = mp.MapperConfig(gnss_bias_model=False).gnss_split(b)
    np.testing.assert_allclose(off[0], 0.0)
    np.testing.assert_allclose(off[1], cov)


def test_degenerate_vd_covariance_is_refused_before_any_state_change():
    # σ = 0 everywhere: MUCM's R is 0 up to round-off (eigenvalue −9e-17 here), so no
    # innovation covariance could be factorised later; the step refuses it up front.
    obs0, truth = _scene()
    m = mp.DPIMapper()
    o, vd, bc, _ = _epoch(0.0, obs0, truth, True)
    m.step(0.0, o, vd, bc)
    n, t = len(m.bank), m.t
    zero = VDPID(0.1, polar=PolarMeasurement(1.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    with pytest.raises(InputError, match="converted position covariance"):
        m.step(0.1, o, [zero], [])
    assert len(m.bank) == n and m.t == t
