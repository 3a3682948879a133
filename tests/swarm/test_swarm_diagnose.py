"""testbed.experiments.swarm_diagnose: the coverage geometry against VDSensing's detections, the
cause
breakdown against the run's own scores, and the flaw the BIM position gate fixes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_swarmstudy_study import LinearMotion  # constant-velocity nodes

from pipeline.mapper import MapperConfig
from testbed.experiments.swarm_diagnose import Probe, classify, diagnose_run, in_vd_coverage
from testbed.sensing.radar import RadarConfig
from testbed.swarm.sensing import CameraPerformance, SensingConfig, VDSensing
from testbed.swarm.study import MethodSim, StudyConfig, Swarm


def test_coverage_is_exactly_where_a_perfect_camera_detects():
    # Oracle: VDSensing itself with recall 1 in every bin, no false alarms and a radar that
    # covers only 1–2 m (targets are >= 3 m away): a target is detected iff it is covered.
    cam = CameraPerformance(recall=(1.0, 1.0, 1.0, 1.0), false_positives_per_frame=0.0)
    radar = RadarConfig(min_range_m=1.0, max_range_m=2.0, clutter_rate_per_scan=0.0)
    rng = np.random.default_rng(4)
    for coverage in ("ring", "sphere"):
        cfg = SensingConfig(camera=cam, radar=radar, vd_coverage=coverage)
        sens = VDSensing(cfg, ["quad"] * 400, ["red"] * 400)
        p = rng.uniform(-90, 90, (400, 3))
        p[0] = 0.0
        r = np.linalg.norm(p[1:], axis=1)
        p = np.vstack([p[0], p[1:][r >= 3.0]])
        v = np.zeros_like(p)
        v[0] = [3.0, 4.0, 0.0]
        det = sens.sense(0.0, p, v, rng)
        seen = set(det.truth[0])
        cover = {j for j in range(1, len(p)) if in_vd_coverage(cfg, p[0], v[0], p[j])}
        assert seen == cover, coverage
        assert 20 < len(cover) < len(p) - 1  # both cases occur


def test_intended_receiver_above_the_camera_band_is_outside_vd():
    # Sender 0 flies east; node 1 is 20 m behind and 25 m above (elevation 51°: above the
    # ring's ±27.9° and the radar's ±15°), closing in: intended, never seen, so never reached.
    p0 = np.array([[300, 300, 50], [280, 300, 75], [330, 300, 50]], float)
    v = np.array([[10, 0, 0], [12, 0, 0], [10, 0, 0]], float)
    row, b = _scripted_run(p0, v, "dpi")
    assert (row["ri"], row["ni"]) == (0, 1)
    assert dict(b.missed) == {"outside_vd": 1}


@pytest.mark.slow
def test_breakdown_accounts_for_every_miss_and_disturbance_and_gate_removes_clutter():
    base = StudyConfig(uavs=40, max_speed=20.0, duration_s=4.0, methods=("dpi",))
    paper = dataclasses.replace(base, mapper=MapperConfig())  # the paper's BIM, no gate
    b0, row0 = diagnose_run(paper, 0, 0)
    b1, row1 = diagnose_run(base, 0, 0)
    for b, row in ((b0, row0), (b1, row1)):
        # independent count: the run's own ECCounts
        assert (b.ri, b.ni, b.ru) == (row["ri"], row["ni"], row["ru"])
        assert sum(b.missed.values()) == b.ni and sum(b.disturbed.values()) == b.ru
    # Without the gate most disturbances are false-alarm tracks holding a far UAV's D-ID
    # (measured on this run: 5 of 5, no intended receiver in its 40 messages); with it they
    # vanish and the mapping improves (0.954 → 0.994 on this run).
    assert b0.disturbed["clutter_track"] >= 0.7 * b0.ru > 0
    assert b1.disturbed["clutter_track"] <= 0.1 * max(b0.disturbed["clutter_track"], 1)
    assert row1["mapping_accuracy"] > row0["mapping_accuracy"]


def _scripted_run(p0, v, method, t_msg=2.5, **kw):
    cfg = StudyConfig(uavs=len(p0), duration_s=1.0, warmup_s=2.0, drain_s=0.5,
                      methods=(method,), ec_per_s=1, **kw)
    n = len(p0)
    sw = Swarm(LinearMotion(p0, v), ["quad", "hex", "quad", "hex"][:n],
               ["black", "white", "red", "grey"][:n], [(t_msg, 0)],
               tuple(np.random.SeedSequence(7).spawn(4)))
    probe = Probe(n)
    sim = MethodSim(cfg, sw, method, probe=probe)
    return sim.run(), classify(sim, probe)


def test_dpi_ad_reaches_the_neighbour_its_vd_cannot_see_from_its_beacon():
    # The scene of test_intended_receiver_above_the_camera_band_is_outside_vd: its beacons
    # say where node 1 is, so dpi_ad addresses it; node 2 (ahead) is not addressed.
    p0 = np.array([[300, 300, 50], [280, 300, 75], [330, 300, 50]], float)
    v = np.array([[10, 0, 0], [12, 0, 0], [10, 0, 0]], float)
    row, b = _scripted_run(p0, v, "dpi_ad")
    assert (row["ri"], row["ni"], row["ru"]) == (1, 0, 0)
    assert not b.missed and not b.disturbed


def test_selection_sees_the_geometry_at_generation_not_at_the_last_vd_epoch():
    # Rule radius 25 m (inside the radar's reach: σ_r 0.1 m). Node 1 closes in from behind at
    # 40 m/s relative: 27 m behind at the last VD epoch (2.5 s), 23.4 m at the message
    # (2.59 s). Evaluated on the epoch's tracks it would be outside R (2 m margin, the track's
    # relative error is the radar's and the own fix's white 0.3 m); predicted, it is inside.
    from pipeline.ec import IntendedRule

    v = np.array([[10, 0, 0], [50, 0, 0]], float)
    p_epoch = np.array([[300, 300, 75], [273, 300, 75]], float)
    p0 = p_epoch - v * 2.5
    # max_speed 50 m/s: node 1's speed (the birth velocity prior follows it, σ = 25 m/s)
    row, b = _scripted_run(p0, v, "dpi", t_msg=2.59, rule=IntendedRule(radius_m=25.0),
                           max_speed=50.0)
    assert np.linalg.norm(p_epoch[1] - p_epoch[0]) > 25.0
    assert (row["ri"], row["ni"], row["ru"]) == (1, 0, 0), dict(b.missed)


def _dpi_ad_sim(**kw):
    p0 = np.array([[300, 300, 50], [280, 300, 75], [330, 300, 50]], float)
    v = np.array([[10, 0, 0], [12, 0, 0], [10, 0, 0]], float)
    cfg = StudyConfig(uavs=3, duration_s=1.0, warmup_s=2.0, drain_s=0.5, methods=("dpi_ad",),
                      ec_per_s=1, **kw)
    sw = Swarm(LinearMotion(p0, v), ["quad", "hex", "quad"], ["black", "white", "red"],
               [(2.5, 0)], tuple(np.random.SeedSequence(7).spawn(4)))
    return MethodSim(cfg, sw, "dpi_ad")


def test_beacon_candidate_covariance_is_the_gnss_error_of_the_relative_state():
    # Oracle: the GNSS generator itself (SwarmGnss, stationary bias + white + velocity noise).
    # Neighbour j beacons at t_b = 1.2 s; the sender takes its own fix at t = 2.0 s; j flies
    # straight (σ_a → 0 so the CV model adds nothing). The error of (beacon extrapolated to t
    # − own fix) against the truth must have covariance ad_candidates' P + sender_cov (the
    # fresh part that intended_probability draws for the sender). Bound per entry: 5 SE of a
    # sample covariance, √((Σ_ii Σ_jj + Σ_ij²)/M).
    from pipeline.pids import ADPID
    from testbed.swarm.sensing import SwarmGnss

    sim = _dpi_ad_sim(mapper=MapperConfig(sigma_a=1e-6, bim_position_gate=0.9999))
    model = sim.gnss.model
    M, tb, t = 40_000, 1.2, 2.0
    pj, vj = np.array([280.0, 300, 75]), np.array([12.0, -3, 1])
    ps, vs = np.array([300.0, 300, 50]), np.array([10.0, 0, 0])
    g = SwarmGnss(2 * M, model, np.random.default_rng(11))
    bp, bv = g.fix(np.arange(M), tb, np.tile(pj, (M, 1)), np.tile(vj, (M, 1)))
    sp, sv = g.fix(np.arange(M, 2 * M), t, np.tile(ps, (M, 1)), np.tile(vs, (M, 1)))
    rel_hat = np.hstack([bp + (t - tb) * bv - sp, bv - sv])
    rel_true = np.r_[pj + (t - tb) * vj - ps, vj - vs]
    emp = np.cov((rel_hat - rel_true).T)
    beacon = ADPID("10.0.0.2", tb, pj, sim.gnss.position_cov, vj, sim.gnss.velocity_cov)
    x, P = sim.strategy.ad_candidates([beacon], t)
    assert np.allclose(x[0], np.r_[pj + (t - tb) * vj, vj])
    model_cov = P[0] + sim.gnss.fresh_state_cov
    se = np.sqrt((np.outer(np.diag(model_cov), np.diag(model_cov)) + model_cov**2) / M)
    assert np.all(np.abs(emp - model_cov) <= 5 * se)
    # the bound can fail: leaving out the sender's own bias (the tracks' frame) breaks it
    without_own_bias = model_cov.copy()
    without_own_bias[:3, :3] -= np.diag(model.bias_sigma**2)
    assert not np.all(np.abs(emp - without_own_bias) <= 5 * se)


def test_dpi_ad_selects_a_beacon_only_neighbour_by_probability_like_its_tracks():
    # A beacon-only neighbour 51 m behind at the message (rule radius 50 m; its 0.1 s old
    # beacon extrapolated at 12 m/s), closing in at 2 m/s: on its mean it is
    # outside R, but with the relative GNSS error (σ ≈ 2.2 m horizontally) P(within) ≈ 0.3,
    # above select_probability 0.1, as for a track. At 60 m (P ≈ 0) neither rule takes it.
    from pipeline.mapper import DPIMapper
    from pipeline.pids import ADPID, ObserverState

    for sp, at_51, at_60 in ((0.1, True, False), (None, False, False)):
        sim = _dpi_ad_sim(select_probability=sp)
        got = []
        for dist in (51.0, 60.0):
            t = 2.0
            obs = ObserverState(t, np.array([300.0, 300, 50]), np.array([10.0, 0, 0]), 0.0)
            b = ADPID("10.0.0.2", t - 0.1, np.array([300.0 - dist - 1.2, 300, 50]),  # at t: dist
                      sim.gnss.position_cov, np.array([12.0, 0, 0]), sim.gnss.velocity_cov)
            mapper = DPIMapper(sim.cfg.mapper)
            mapper.step(t, obs, [], [b])
            got.append(sim.strategy._ad_only(mapper, obs, t) == ["10.0.0.2"])
        assert got == [at_51, at_60], sp
