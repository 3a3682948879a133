"""CSM radar noise model: noise moments, detection probability, clutter, occlusion in PyBullet."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet as pb
import pytest
from scipy import stats

from testbed.sensing.radar import (
    CsmRadar,
    RadarConfig,
    RadarConfigError,
    RadarInputError,
    RadarTarget,
    first_hits,
)
from testbed.sim.world import World, WorldConfig

Z99 = stats.norm.ppf(0.995)


def _target_at(r: float, az: float, el: float, vr: float, vt: float = 1.5) -> RadarTarget:
    # Independent construction from the frame definition: p = r(cosφcosθ, cosφsinθ, sinφ);
    # velocity = v_r along the line of sight plus a tangential part that must not leak into v_r.
    u = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    tangential = np.array([-math.sin(az), math.cos(az), 0.0])
    return RadarTarget("zf1200", 5.0 * np.ones(3) + r * u, np.array([0.3, -0.2, 0.1])
                       + vr * u + vt * tangential)


def _scans(cfg: RadarConfig, targets, n: int, seed: int):
    radar = CsmRadar(cfg, "m300", np.random.default_rng(seed))
    pos, vel = 5.0 * np.ones(3), np.array([0.3, -0.2, 0.1])
    return [radar.scan(0.1 * k, pos, vel, targets) for k in range(n)]


@pytest.mark.slow
def test_measurement_moments_within_99_percent_bounds():
    cfg = RadarConfig(clutter_rate_per_scan=0.0, pd_max=1.0, pd_r50_m=1e3)
    truth = np.array([12.0, math.radians(30.0), math.radians(5.0), -2.5])
    n = 10_000
    scans = _scans(cfg, [_target_at(*truth)], n, seed=4)
    m = np.array([[d.range_m, d.azimuth_rad, d.elevation_rad, d.radial_velocity_m_s]
                  for s in scans for d in s])
    assert m.shape == (n, 4)
    sig = cfg.sigmas
    # mean: s.e. σ/√n; sample σ: s.e. σ/√(2(n−1)) — both at the two-sided 99 % level
    np.testing.assert_array_less(np.abs(m.mean(0) - truth), Z99 * sig / math.sqrt(n))
    np.testing.assert_array_less(np.abs(m.std(0, ddof=1) - sig), Z99 * sig / math.sqrt(2 * (n - 1)))


@pytest.mark.slow
@pytest.mark.parametrize("r, el_deg, expected", [
    (12.0, 0.0, None), (25.0, 3.0, None), (29.0, -10.0, None), (31.0, 0.0, 0.0),
    (10.0, 20.0, 0.0), (0.5, 0.0, 0.0),
])
def test_detection_rate_matches_pd_within_binomial_bounds(r, el_deg, expected):
    cfg = RadarConfig(clutter_rate_per_scan=0.0)
    n = 10_000
    scans = _scans(cfg, [_target_at(r, 1.0, math.radians(el_deg), 0.0)], n, seed=int(r * 10))
    hits = sum(len(s) for s in scans)
    # oracle: the documented logistic written out here, not the module's method
    p = cfg.pd_max / (1 + math.exp((r - cfg.pd_r50_m) / cfg.pd_width_m))
    if expected is not None:
        assert hits == 0
    else:
        lo, hi = stats.binom.interval(0.999, n, p)
        assert lo <= hits <= hi, (r, hits, p)


@pytest.mark.slow
def test_clutter_rate_and_volume_uniformity():
    cfg = RadarConfig(clutter_rate_per_scan=2.0)
    n = 10_000
    dets = [d for s in _scans(cfg, [], n, seed=9) for d in s]
    lo, hi = stats.poisson.interval(0.999, n * cfg.clutter_rate_per_scan)
    assert lo <= len(dets) <= hi
    assert all(d.truth is None for d in dets)
    r = np.array([d.range_m for d in dets])
    th = np.array([d.azimuth_rad for d in dets])
    ph = np.array([d.elevation_rad for d in dets])
    r0, r1 = cfg.min_range_m, cfg.max_range_m
    e0, e1 = cfg.elevation_limits_rad
    # uniform in volume ⇔ r³, θ and sin φ uniform on their intervals
    assert stats.kstest((r**3 - r0**3) / (r1**3 - r0**3), "uniform").pvalue > 1e-3
    assert stats.kstest((th + math.pi) / (2 * math.pi), "uniform").pvalue > 1e-3
    s = (np.sin(ph) - math.sin(e0)) / (math.sin(e1) - math.sin(e0))
    assert stats.kstest(s, "uniform").pvalue > 1e-3


def test_detection_order_carries_no_identity():
    cfg = RadarConfig(clutter_rate_per_scan=1.0, pd_max=1.0, pd_r50_m=1e3)
    scans = _scans(cfg, [_target_at(10.0, 0.5, 0.0, 0.0)], 2000, seed=2)
    first = [s[0].truth is not None for s in scans if len(s) == 2]
    # with one clutter point the target is first half of the time (binomial 99.9 %)
    lo, hi = stats.binom.interval(0.999, len(first), 0.5)
    assert lo <= sum(first) <= hi


def _sphere(world: World, pos, radius: float, owner: str) -> int:
    col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=world.client)
    body = pb.createMultiBody(0.0, col, basePosition=list(pos), physicsClientId=world.client)
    world.claim_body(body, owner)
    return body


def test_occluded_target_is_not_detected_in_pybullet():
    with World(WorldConfig(ground_plane=False)) as world:
        obs = _sphere(world, (0, 0, 10), 0.5, "m300")
        tgt = _sphere(world, (12, 0, 10), 0.5, "zf1200")
        far = _sphere(world, (24, 0, 10), 0.5, "uav3")  # hidden behind zf1200
        blocker = _sphere(world, (6, 0, 10), 0.6, "uav4")
        cfg = RadarConfig(clutter_rate_per_scan=0.0, pd_max=1.0, pd_r50_m=1e3)
        radar = CsmRadar(cfg, "m300", np.random.default_rng(0))
        targets = [RadarTarget("zf1200", np.array([12.0, 0, 10]), np.zeros(3), tgt),
                   RadarTarget("uav3", np.array([24.0, 0, 10]), np.zeros(3), far),
                   RadarTarget("side", np.array([0.0, 8.0, 10]), np.zeros(3), None)]
        seen = {d.truth for d in radar.scan(0.0, np.array([0, 0, 10.0]), np.zeros(3), targets,
                                            world.client, obs)}
        assert seen == {"side"}  # uav4 blocks zf1200, zf1200 blocks uav3; own body never blocks
        pb.resetBasePositionAndOrientation(blocker, [6, 5, 10], [0, 0, 0, 1],
                                           physicsClientId=world.client)
        pb.performCollisionDetection(physicsClientId=world.client)
        seen = {d.truth for d in radar.scan(0.1, np.array([0, 0, 10.0]), np.zeros(3), targets,
                                            world.client, obs)}
        assert seen == {"side", "zf1200"}
        body, dist = first_hits(world.client, [[0, 0, 10]], [[30, 0, 10]], skip_bodies=[obs])
        assert body[0] == tgt and dist[0] == pytest.approx(11.5, abs=1e-3)  # sphere surface


def test_scan_schedule_and_config_errors():
    radar = CsmRadar(RadarConfig(), "m300", np.random.default_rng(0))
    assert radar.due(0.0)
    radar.scan(0.0, np.zeros(3), np.zeros(3), [])
    assert not radar.due(0.05) and radar.due(0.1)
    with pytest.raises(RadarConfigError, match="max_range_m"):
        RadarConfig(min_range_m=40.0)
    with pytest.raises(RadarConfigError, match="pd_max"):
        dataclasses.replace(RadarConfig(), pd_max=1.5)


NAN3 = np.array([0.0, math.nan, 0.0])


@pytest.mark.parametrize("t, pos, vel, tgt_pos, tgt_vel, what", [
    (0.0, NAN3, np.zeros(3), np.ones(3) * 10, np.zeros(3), "observer position"),
    (0.0, np.zeros(3), np.array([math.inf, 0, 0]), np.ones(3) * 10, np.zeros(3),
     "observer velocity"),
    (0.0, np.zeros((1, 3)), np.zeros(3), np.ones(3) * 10, np.zeros(3), "observer position"),
    (0.0, np.zeros(3), np.zeros(3), np.array([10.0, 0.0, math.nan]), np.zeros(3),
     "target 'zf1200' position"),
    (0.0, np.zeros(3), np.zeros(3), np.ones(3) * 10, np.zeros(2), "target 'zf1200' velocity"),
    (math.nan, np.zeros(3), np.zeros(3), np.ones(3) * 10, np.zeros(3), "time"),
])
def test_scan_refuses_non_finite_or_misshapen_input_before_any_change(t, pos, vel, tgt_pos,
                                                                      tgt_vel, what):
    """A NaN used to fail every FOV comparison and silently give no detection; now it is the
    radar's typed error (a RadarConfigError subclass) naming the input, and neither the scan
    schedule nor the random stream moves."""
    radar = CsmRadar(RadarConfig(), "m300", np.random.default_rng(0))
    draws = radar.rng.bit_generator.state
    with pytest.raises(RadarInputError, match=what) as exc:
        radar.scan(t, pos, vel, [RadarTarget("zf1200", tgt_pos, tgt_vel)])
    assert isinstance(exc.value, RadarConfigError) and isinstance(exc.value, ValueError)
    assert radar.due(0.0) and radar.rng.bit_generator.state == draws
