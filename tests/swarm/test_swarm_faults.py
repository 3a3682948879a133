"""Fault injection in the swarm EC study (testbed.trust.faults on testbed.swarm via
testbed.swarm.trust):
per-link loss statistics against the Gilbert–Elliott formulas, manoeuvres against the analytic
displacement, VD misses against the binomial rate, the sweep identity, CLI parsing, and a run
with every fault at once that must finish with finite scores."""

import json
import math

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.swarm.study import MethodSim, StudyConfig, make_swarm, run_seed, run_study
from testbed.swarm.sweep import SweepError, SweepSpec, jsonable, run_sweep
from testbed.trust.faults import (
    FaultConfig,
    FaultInjector,
    GilbertElliott,
    Manoeuvre,
    Span,
    faults_from_options,
)


def _z(k, n, p):
    """Standard score of k successes in n Bernoulli(p) trials."""
    return (k - n * p) / math.sqrt(n * p * (1 - p))


def test_link_loss_iid_rate_and_independence_of_links(rng):
    inj = FaultInjector(FaultConfig(packet_loss=0.3), rng)
    rx = np.arange(40)
    lost = np.array([inj.link_lost(0.0, "10.0.0.0", rx) for _ in range(500)])
    # each of the 20 000 link draws is Bernoulli(0.3): |z| < 4 (a 6e-5 two-sided chance)
    assert abs(_z(lost.sum(), lost.size, 0.3)) < 4
    assert inj.counters["lost"] == lost.sum()
    # links are independent: the correlation of two receivers' loss series is ~N(0, 1/500)
    c = np.corrcoef(lost[:, 0], lost[:, 1])[0, 1]
    assert abs(c) < 4 / math.sqrt(500)


def test_link_loss_bursts_follow_each_links_gilbert_elliott_chain(rng):
    ge = GilbertElliott.from_loss(0.3, 4.0)  # mean loss 0.3, mean burst 4 packets
    inj = FaultInjector(FaultConfig(burst=ge), rng)
    rx = np.arange(50)
    lost = np.array([inj.link_lost(float(k), "10.0.0.1", rx) for k in range(2000)])
    # stationary loss π_B = 0.3; the samples are correlated (bursts), so the standard error
    # is inflated by the chain's variance factor (1 + λ)/(1 − λ), λ = 1 − p_gb − p_bg
    lam = 1 - ge.p_good_to_bad - ge.p_bad_to_good
    se = math.sqrt(0.3 * 0.7 / lost.size * (1 + lam) / (1 - lam))
    assert abs(lost.mean() - 0.3) < 4 * se
    # burst length per link: geometric with mean 1/p_bg = 4, sd √(1 − p)/p
    bursts = []
    for j in range(rx.size):
        x = np.concatenate([[0], lost[:, j].astype(int), [0]])
        d = np.diff(x)
        bursts += list(np.flatnonzero(d == -1) - np.flatnonzero(d == 1))
    p = ge.p_bad_to_good
    assert abs(np.mean(bursts) - 4.0) < 4 * math.sqrt(1 - p) / p / math.sqrt(len(bursts))
    # the chains are per link: two receivers' series are uncorrelated
    assert abs(np.corrcoef(lost[:, 3], lost[:, 4])[0, 1]) < 4 * math.sqrt((1 + lam) / (1 - lam)
                                                                           / 2000)


def test_loss_only_inside_the_fault_span(rng):
    inj = FaultInjector(FaultConfig(packet_loss=1.0, active=(Span(1.0, 2.0),)), rng)
    rx = np.arange(5)
    assert not inj.link_lost(0.5, "10.0.0.0", rx).any()
    assert inj.link_lost(1.5, "10.0.0.0", rx).all()
    assert not inj.link_lost(2.0, "10.0.0.0", rx).any()


def test_manoeuvre_moves_the_shared_paths_by_the_analytic_displacement():
    m = Manoeuvre("10.0.0.3", 1.5, (0.0, 12.0, -2.0), duration=1.0)
    clean_cfg = StudyConfig(uavs=10, duration_s=2.0, methods=("dpi",))
    cfg = StudyConfig(uavs=10, duration_s=2.0, methods=("dpi",),
                      faults=FaultConfig(manoeuvres=(m,)))
    a = make_swarm(clean_cfg, run_seed(0, 10, 20.0, 0)).paths  # a fresh sequence each: spawn
    b = make_swarm(cfg, run_seed(0, 10, 20.0, 0)).paths  # advances the one it is called on
    for t in (0.5, 1.5, 1.8, 2.4, 3.5):
        # displacement clip(t − 1.5, 0, 1)·Δv on node 3 only; velocity step inside [1.5, 2.5)
        want = min(max(t - 1.5, 0.0), 1.0) * np.array(m.delta_v)
        d = b.positions(t) - a.positions(t)
        np.testing.assert_allclose(d[3], want, atol=1e-9)
        np.testing.assert_allclose(np.delete(d, 3, axis=0), 0.0, atol=0)
        dv = b.velocities(t)[3] - a.velocities(t)[3]
        np.testing.assert_allclose(dv, np.array(m.delta_v) * (1.5 <= t < 2.5), atol=1e-12)


@pytest.mark.slow
def test_detector_misses_remove_the_binomial_share_of_vd_detections():
    cfg = StudyConfig(uavs=20, duration_s=1.0, methods=("dpi",),
                      faults=FaultConfig(detector_miss=0.2))
    sw = make_swarm(cfg, run_seed(0, 20, 20.0, 0))
    sim = MethodSim(cfg, sw, "dpi")
    row = sim.run()
    missed, kept = row["fault_missed"], sim.stats["vd_detections"]
    assert abs(_z(missed, missed + kept, 0.2)) < 4


@pytest.mark.slow
def test_every_fault_at_once_runs_to_finite_scores_and_counts_each_fault():
    faults = faults_from_options(
        packet_loss=0.3, burst_length=3.0, detector_miss=0.2, fault_span="1:2.5",
        sensor_dropouts=["radar:1.5:2"], gnss_outages=["10.0.0.2:1:2.5", "1.2:1.4"],
        gnss_outage_mode="hold", clock_offsets=["0.2", "10.0.0.4:-0.3"],
        manoeuvres=["10.0.0.5:1.5:0,15,0:1"])
    cfg = StudyConfig(uavs=20, duration_s=1.5, methods=("broadcast", "dpi"), faults=faults)
    rows, _ = run_study(cfg, 0, 0)
    dpi = rows[1]
    for k in ("fault_burst_lost", "fault_missed", "fault_sensor_dropped", "fault_gnss_held",
              "fault_clamped"):
        assert dpi[k] > 0, k
    assert math.isfinite(dpi["mapping_accuracy"]) and 0 <= dpi["mapping_accuracy"] <= 1
    assert jsonable(rows) == jsonable(run_study(cfg, 0, 0)[0])  # same seed, same numbers
    # GNSS outage "drop" for every UAV: no beacon is sent in the span
    drop = StudyConfig(uavs=20, duration_s=1.5, methods=("dpi",),
                       faults=FaultConfig(gnss_outages=(Span(1.0, 2.0),)))
    sim = MethodSim(drop, make_swarm(drop, run_seed(0, 20, 20.0, 0)), "dpi")
    sent = []
    sim.net.add_receiver(lambda d: sent.append(d.packet.payload.t_s)
                         if d.packet.kind == "beacon" else None)
    row = sim.run()
    assert row["fault_no_fix_beacons"] > 0 and row["fault_gnss_dropped"] == \
        row["fault_no_fix_beacons"]
    assert not any(1.0 <= t < 2.0 for t in sent) and sent


def test_faults_are_part_of_the_sweep_identity(tmp_path):
    a = SweepSpec(uavs=(10,), max_speeds=(20.0,), runs=1, duration_s=1.0, methods=("dpi",),
                  faults=FaultConfig(packet_loss=0.3, detector_miss=0.2,
                                     manoeuvres=(Manoeuvre("10.0.0.1", 1.0, (1.0, 0, 0)),)))
    run_sweep(a, tmp_path, limit=0, progress=False)
    assert json.loads((tmp_path / "sweep.json").read_text())["faults"]["packet_loss"] == 0.3
    run_sweep(a, tmp_path, limit=0, progress=False)  # the same faults resume
    for other in (SweepSpec(**{**a.__dict__, "faults": FaultConfig(packet_loss=0.1)}),
                  SweepSpec(**{**a.__dict__, "faults": None}),
                  SweepSpec(**{**a.__dict__, "auth": "hmac"})):
        with pytest.raises(SweepError):
            run_sweep(other, tmp_path, limit=0, progress=False)
    # an older folder without faults stays valid: no key is written for the defaults
    assert "faults" not in SweepSpec(uavs=(10,)).to_json()
    assert "auth" not in SweepSpec(uavs=(10,)).to_json()


def test_bad_fault_options_raise_typed_errors_naming_the_option():
    assert faults_from_options() is None
    for kw, name in (({"gnss_outages": ["1:2:3:4"]}, "--gnss-outage"),
                     ({"clock_offsets": ["10.0.0.1:x"]}, "--clock-offset"),
                     ({"manoeuvres": ["10.0.0.1:1:0,1"]}, "--manoeuvre"),
                     ({"sensor_dropouts": ["lidar:1:2"]}, "--sensor-dropout"),
                     ({"burst_length": 3.0}, "--burst-length"),
                     ({"fault_span": "2", "packet_loss": 0.1}, "--fault-span")):
        with pytest.raises(ConfigError, match=name):
            faults_from_options(**kw)
    with pytest.raises(ConfigError, match=r"10\.0\.0\.30"):
        StudyConfig(uavs=20, faults=faults_from_options(manoeuvres=["10.0.0.30:1:0,0,1"]))
    with pytest.raises(ConfigError, match="fault target"):
        SweepSpec(uavs=(10, 40), faults=faults_from_options(clock_offsets=["10.0.0.20:0.1"]))
    with pytest.raises(ConfigError, match="duration"):
        Manoeuvre("10.0.0.1", 1.0, (0, 0, 1), duration=0.0)
