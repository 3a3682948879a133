"""Fault injection (testbed.trust.faults): each fault against its probability model, and the
recovery of the mapping under faults on the synthetic swarm through the mapper."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.pids import ADPID, VDPID, PolarMeasurement
from testbed.errors import ConfigError
from testbed.experiments.fault_recovery import recovery_study
from testbed.trust.faults import (
    FaultConfig,
    FaultInjector,
    GilbertElliott,
    Manoeuvre,
    Span,
)

COV = np.diag([5.0, 5.0, 10.0])


def _beacon(d="a", t=0.0, p=(0.0, 0.0, 0.0), v=(1.0, 0.0, 0.0)):
    return ADPID(d, t, np.array(p, float), COV, np.array(v, float), 0.09 * np.eye(3))


def _vd(source="camera"):
    return VDPID(0.0, polar=PolarMeasurement(10.0, 0.1, 0.0, 0.5, 0.01, 0.01), source=source)


def test_iid_loss_and_detector_miss_rates(rng):
    # Binomial: n = 20 000 trials at p = 0.3 (SE 0.0032) and 0.2 (SE 0.0028); ±4 SE.
    inj = FaultInjector(FaultConfig(packet_loss=0.3, detector_miss=0.2), rng)
    n = 20_000
    b = [_beacon()]
    kept = sum(len(inj.beacons(0.0, b)) for _ in range(n))
    assert 1 - kept / n == pytest.approx(0.3, abs=4 * 0.0032)
    vd = [_vd()]
    seen = sum(len(inj.vd(0.0, vd)) for _ in range(n))
    assert 1 - seen / n == pytest.approx(0.2, abs=4 * 0.0028)


def test_gilbert_elliott_loss_and_burst_length(rng):
    # from_loss(0.3, 4): p_bg = 1/4, p_gb = 0.3·0.25/0.7; stationary loss 0.3, mean burst 4
    # packets (geometric sojourn). Monte Carlo over 40 000 packets of one sender: loss within
    # ±0.02 (bursts correlate the losses: SE ≈ √(p(1−p)·(1+ρ)/(1−ρ)/n) ≈ 0.006 with ρ = 0.68,
    # the chain's lag-one correlation 1 − p_gb − p_bg), mean run of losses within ±10 %.
    ge = GilbertElliott.from_loss(0.3, 4.0)
    assert ge.mean_loss == pytest.approx(0.3) and ge.mean_burst == pytest.approx(4.0)
    inj = FaultInjector(FaultConfig(burst=ge), rng)
    b = [_beacon()]
    lost = np.array([not inj.beacons(0.0, b) for _ in range(40_000)])
    assert lost.mean() == pytest.approx(0.3, abs=0.02)
    edges = np.diff(np.r_[0, lost.astype(int), 0])
    runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    assert runs.mean() == pytest.approx(4.0, rel=0.1)


def test_spans_sensor_dropout_gnss_outage_and_clock_offset(rng):
    cfg = FaultConfig(packet_loss=1.0, active=(Span(10.0, 20.0),),
                      sensor_dropouts=(Span(0.0, 5.0, "radar"),),
                      gnss_outages=(Span(30.0, 40.0, "a"),), gnss_outage_mode="hold",
                      clock_offsets=(("b", 0.5),))
    inj = FaultInjector(cfg, rng)
    assert inj.beacons(9.9, [_beacon(t=9.9)]) and not inj.beacons(10.0, [_beacon(t=10.0)])
    assert inj.beacons(20.0, [_beacon(t=20.0)])
    vd = inj.vd(1.0, [_vd("radar"), _vd("camera")])
    assert [p.source for p in vd] == ["camera"]
    assert len(inj.vd(5.0, [_vd("radar")])) == 1
    # GNSS outage "hold": the last fix before it, dead-reckoned: at 29 s p = 0, v = 1 m/s east;
    # at 32 s → p = 3 m, cov grown by τ²·C_v + (½·3·τ²)² = 9·0.09 + 13.5² per axis
    inj.beacons(29.0, [_beacon(t=29.0)])
    held = inj.beacons(32.0, [_beacon(t=32.0, p=(100.0, 0, 0))])[0]
    np.testing.assert_allclose(held.position, [3.0, 0, 0])
    np.testing.assert_allclose(np.diag(held.position_cov), np.diag(COV) + 0.81 + 13.5**2)
    drop = FaultInjector(dataclasses.replace(cfg, gnss_outage_mode="drop"), rng)
    assert drop.beacons(32.0, [_beacon(t=32.0)]) == []
    # clock offset +0.5 s: a stamp of 31.4 s reads 31.9 s; 31.6 s reads 32.1 s, 0.1 s after the
    # receiver's 32.0 s (within the 0.5 s tolerance): clamped to 32.0 s; with a +2 s offset
    # (2 s ahead > 0.5 s) the beacon is dropped
    assert inj.beacons(32.0, [_beacon("b", 31.4)])[0].t == pytest.approx(31.9)
    assert inj.beacons(32.0, [_beacon("b", 31.6)])[0].t == 32.0
    assert inj.counters["clamped"] == 1
    ahead = FaultInjector(FaultConfig(clock_offsets=(("b", 2.0),)), rng)
    assert ahead.beacons(32.0, [_beacon("b", 31.6)]) == []
    assert ahead.counters["future"] == 1


def test_manoeuvres_due_and_bad_configs():
    cfg = FaultConfig(manoeuvres=(Manoeuvre("a", 5.0, (3.0, 0.0, 0.0)),
                                  Manoeuvre("b", 7.0, (0.0, -2.0, 0.0))))
    assert [m.d_id for m in cfg.manoeuvres_due(4.9, 5.0)] == ["a"]
    assert cfg.manoeuvres_due(5.0, 6.9) == []
    for bad in ({"packet_loss": 1.5}, {"detector_miss": -0.1}, {"gnss_outage_mode": "x"},
                {"clock_offsets": (("a", float("nan")),)}):
        with pytest.raises(ConfigError):
            FaultConfig(**bad)
    with pytest.raises(ConfigError):
        Span(2.0, 1.0)
    with pytest.raises(ConfigError):
        GilbertElliott(0.0, 0.0)


@pytest.mark.slow
def test_mapping_survives_30pct_loss_and_20pct_misses_and_recovers_within_2s():
    # 20 neighbours, fault (30 % beacon loss on top of the swarm's 5 %, 20 % detector misses)
    # from 8 s to 16 s, paired with a clean mapper on the same swarm.
    # Floors: ≥ 0.90 accuracy pooled over the fault and in every 0.5 s bin of it; back within
    # 3 binomial SE of the clean mapper per bin within 2 s of the fault's end.
    r = recovery_study(seeds=range(2), k=20, duration=22.0, fault=(8.0, 16.0))
    assert r["during"] >= 0.90 and r["min_bin_during"] >= 0.90
    assert r["recovery_s"] is not None and r["recovery_s"] <= 2.0
    assert r["counters"]["lost"] > 0 and r["counters"]["missed"] > 0


@pytest.mark.slow
def test_every_fault_at_once_degrades_and_recovers_without_a_crash():
    # All faults together on a 10-neighbour swarm (mapper with the spoof detector): bursts
    # (mean loss 0.3, bursts of 3 beacons), 20 % misses, radar dropout, a GNSS outage with held
    # fixes, clock offsets of ±0.3 s, a 6 m/s sudden manoeuvre; faults during 5–12 s. The
    # pipeline must not raise, and from 3 s after the faults the mapping is right on ≥ 90 % of
    # the VD P-IDs (the clean mapper measures 0.99+ here). A flag on an honest vehicle may
    # happen under these faults; the mapping must recover regardless.
    from pipeline.mapper import DPIMapper
    from pipeline.spoofing import SpoofDetector, synthetic_visibility
    from testbed.experiments.synthetic_swarm import SwarmConfig, SyntheticSwarm

    cfg = SwarmConfig(k=10)
    sw = SyntheticSwarm(cfg, np.random.default_rng(11))
    ids = sw.d_ids
    fc = FaultConfig(burst=GilbertElliott.from_loss(0.3, 3.0), detector_miss=0.2,
                     active=(Span(5.0, 12.0),), sensor_dropouts=(Span(6.0, 8.0, "radar"),),
                     gnss_outages=(Span(7.0, 10.0, ids[3]),), gnss_outage_mode="hold",
                     clock_offsets=((ids[4], 0.3), (ids[5], -0.3)),
                     manoeuvres=(Manoeuvre(ids[2], 8.0, (6.0, 0.0, 0.0)),))
    inj = FaultInjector(fc, np.random.default_rng(12))
    m = DPIMapper(spoof_detector=SpoofDetector(synthetic_visibility(cfg)))
    hit = n = 0
    t_prev = 0.0
    for _ in range(200):
        ep = sw.step()
        for mv in fc.manoeuvres_due(t_prev, ep.t):
            sw.vel[ids.index(mv.d_id)] += np.array(mv.delta_v)
        t_prev = ep.t
        vd, truth = inj.vd(ep.t, ep.vd_pids, ep.vd_truth)
        tracks = m.step(ep.t, ep.observer, vd, inj.beacons(ep.t, ep.beacons))
        if ep.t >= 15.0:
            for tr in tracks:
                if tr.vd_index is not None:
                    n += 1
                    hit += tr.d_id == truth[tr.vd_index]
    assert n > 0 and hit / n >= 0.90
    assert inj.counters["burst_lost"] and inj.counters["gnss_held"] and inj.counters["missed"]
