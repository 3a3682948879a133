"""Random waypoint: stationary from t = 0, inside the box, reproducible, bad input rejected."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from testbed.swarm.errors import MobilityError
from testbed.swarm.mobility import (
    RandomWaypoint,
    RandomWaypointConfig,
    StaticPositions,
    WaypointDraws,
    mean_leg_length,
    stationary_mean_speed,
)

N = 20_000  # independent nodes: at any fixed t their speeds are i.i.d. draws of the speed law
TIMES = (0.0, 5.0, 30.0, 120.0)


def _speed_law_moments(v_min: float, v_max: float) -> tuple[float, float]:
    """Mean and standard deviation of f(v) ∝ 1/v on [v_min, v_max] (textbook integrals)."""
    ln = math.log(v_max / v_min)
    m1 = (v_max - v_min) / ln
    m2 = (v_max**2 - v_min**2) / (2 * ln)
    return m1, math.sqrt(m2 - m1**2)


def test_stationary_mean_speed_formula() -> None:
    assert stationary_mean_speed(5.0, 20.0) == pytest.approx(15 / math.log(4))
    assert stationary_mean_speed(5.0, 20.0) == pytest.approx(10.82, abs=0.005)
    assert stationary_mean_speed(5.0, 5.0) == 5.0


@pytest.mark.parametrize("v_max", [20.0, 60.0])
def test_mean_speed_is_stationary_from_time_zero(v_max: float) -> None:
    # At each t the N node speeds are i.i.d. with the stationary law (nodes are independent);
    # their mean has standard error σ/√N (σ from the law's moments: 4.27 m/s for 5–20 m/s,
    # so 0.030 m/s). 4.5 standard errors per time: false-alarm probability < 1e-5 per check.
    mob = RandomWaypoint(N, RandomWaypointConfig(v_max=v_max), np.random.default_rng(7))
    mean, sd = _speed_law_moments(5.0, v_max)
    tol = 4.5 * sd / math.sqrt(N)
    for t in TIMES:
        assert mob.speeds(t).mean() == pytest.approx(mean, abs=tol), t


def test_speed_distribution_is_the_stationary_law() -> None:
    # KS test against the CDF F(v) = ln(v/v_min)/ln(v_max/v_min) at t = 0 and later.
    mob = RandomWaypoint(N, RandomWaypointConfig(), np.random.default_rng(8))
    cdf = lambda v: np.log(v / 5.0) / math.log(4.0)  # noqa: E731
    for t in (0.0, 60.0):
        assert stats.kstest(mob.speeds(t), cdf).pvalue > 1e-3


def test_naive_start_is_not_stationary() -> None:
    # The check above can fail: a uniform-speed start has mean 12.5 m/s at t = 0, ≫ tolerance.
    mob = RandomWaypoint(N, RandomWaypointConfig(init="uniform"), np.random.default_rng(9))
    mean, sd = _speed_law_moments(5.0, 20.0)
    assert abs(mob.speeds(0.0).mean() - mean) > 20 * sd / math.sqrt(N)


def test_spatial_distribution_is_stationary() -> None:
    # Positions at t = 0 (stationary start) and at t = 400 s (≈ 12 mean legs later, long after
    # any start-up transient) come from two independent runs: a two-sample KS test per axis.
    a = RandomWaypoint(N, RandomWaypointConfig(), np.random.default_rng(10)).positions(0.0)
    b = RandomWaypoint(N, RandomWaypointConfig(), np.random.default_rng(11)).positions(400.0)
    for k in range(3):
        assert stats.ks_2samp(a[:, k], b[:, k]).pvalue > 1e-3
    # ... while nodes crowd the centre: fewer than uniform in the outer tenth of x.
    outer = np.mean((a[:, 0] < 60) | (a[:, 0] > 540))
    assert outer < 0.2 - 4 * math.sqrt(0.2 * 0.8 / N)


def test_pause_stationarity() -> None:
    # With a 20 s pause the moving fraction is E[T_move]/(E[T_move] + p), E[T_move] =
    # E[L]·E[1/V]; the mean speed over all nodes is that fraction times the moving mean, at
    # every t. E[L] from the quadrature is checked against 10^6-pair Monte Carlo (σ ≈ 0.15 m).
    rng = np.random.default_rng(12)
    box = np.array([600.0, 600.0, 150.0])
    mc = np.linalg.norm((rng.random((10**6, 3)) - rng.random((10**6, 3))) * box, axis=1).mean()
    assert mean_leg_length((600.0, 600.0, 150.0)) == pytest.approx(mc, abs=0.8)
    e_move = mc * math.log(4.0) / 15.0
    frac = e_move / (e_move + 20.0)
    mob = RandomWaypoint(N, RandomWaypointConfig(pause_s=20.0), np.random.default_rng(13))
    mean, sd = _speed_law_moments(5.0, 20.0)
    # Per-node speed: 0 w.p. 1 − frac, else the law; variance of that mixture.
    var = frac * (sd**2 + mean**2) - (frac * mean) ** 2
    tol = 4.5 * math.sqrt(var / N)
    for t in (0.0, 40.0, 150.0):
        assert mob.speeds(t).mean() == pytest.approx(frac * mean, abs=tol), t


def test_nodes_stay_in_the_box_and_move_at_their_speed() -> None:
    mob = RandomWaypoint(200, RandomWaypointConfig(v_max=60.0), np.random.default_rng(3))
    box = np.array([600.0, 600.0, 150.0])
    prev = mob.positions(0.0)
    dt = 0.05
    for k in range(1, 4000):
        p = mob.positions(k * dt)
        assert np.all(p >= -1e-9) and np.all(p <= box + 1e-9)
        # A node never covers more than v_max·dt in dt (straight legs, constant speed).
        assert np.all(np.linalg.norm(p - prev, axis=1) <= 60.0 * dt + 1e-9)
        prev = p
    s = mob.speeds(4000 * dt)
    assert np.all((s >= 5.0 - 1e-9) & (s <= 60.0 + 1e-9))


def test_positions_follow_velocities_exactly_within_a_leg() -> None:
    mob = RandomWaypoint(50, RandomWaypointConfig(), np.random.default_rng(4))
    p0, v0 = mob.positions(10.0), mob.velocities(10.0)
    p1 = mob.positions(10.01)
    same_leg = np.linalg.norm(mob.velocities(10.01) - v0, axis=1) < 1e-12
    assert same_leg.sum() > 40
    np.testing.assert_allclose(p1[same_leg], p0[same_leg] + 0.01 * v0[same_leg], atol=1e-9)


def test_same_seed_same_paths() -> None:
    a = RandomWaypoint(30, RandomWaypointConfig(pause_s=2.0), np.random.default_rng(5))
    b = RandomWaypoint(30, RandomWaypointConfig(pause_s=2.0), np.random.default_rng(5))
    c = RandomWaypoint(30, RandomWaypointConfig(pause_s=2.0), np.random.default_rng(6))
    for t in np.linspace(0, 300, 31):
        pa, pb = a.positions(t), b.positions(t)
        assert np.array_equal(pa, pb)
    assert not np.array_equal(a.positions(300.0), c.positions(300.0))


@pytest.mark.parametrize(
    "kwargs",
    [{"v_min": 0.0}, {"v_max": 4.0}, {"box_m": (600.0, -1.0, 150.0)}, {"pause_s": -1.0},
     {"init": "warm"}],
)
def test_bad_config_raises(kwargs: dict) -> None:
    with pytest.raises(MobilityError):
        RandomWaypointConfig(**kwargs)


def test_bad_queries_raise() -> None:
    mob = RandomWaypoint(3, RandomWaypointConfig(), np.random.default_rng(0))
    mob.positions(2.0)
    with pytest.raises(MobilityError, match="backwards"):
        mob.positions(1.0)
    with pytest.raises(MobilityError):
        RandomWaypoint(0, RandomWaypointConfig(), np.random.default_rng(0))
    with pytest.raises(MobilityError):
        StaticPositions(np.zeros((3, 2)))


def test_every_random_waypoint_takes_its_legs_from_the_shared_draws() -> None:
    # One stream of draws, three consumers: the bare draws, the naive-start random waypoint
    # (start, destination, speed) and the synthetic swarm (position, waypoint, speed) read the
    # same numbers from the same seed.
    from testbed.experiments.synthetic_swarm import SwarmConfig, SyntheticSwarm

    box, n = (600.0, 600.0, 150.0), 9
    d = WaypointDraws(np.random.default_rng(5), box, 5.0, 40.0)
    p, w, s = d.points(n), d.points(n), d.speeds(n)
    assert np.all((p >= 0) & (p <= np.array(box))) and np.all((s >= 5.0) & (s <= 40.0))
    mob = RandomWaypoint(n, RandomWaypointConfig(v_max=40.0, init="uniform"),
                         np.random.default_rng(5))
    np.testing.assert_array_equal(mob.positions(0.0), p)
    np.testing.assert_allclose(mob.speeds(0.0), s, rtol=1e-12)  # |v| recomputed from the leg
    np.testing.assert_allclose(mob.velocities(0.0) / s[:, None],
                               (w - p) / np.linalg.norm(w - p, axis=1)[:, None], rtol=1e-12)
    sw = SyntheticSwarm(SwarmConfig(k=n - 1, v_max=40.0), np.random.default_rng(5))
    np.testing.assert_array_equal(sw.pos, p)
    np.testing.assert_array_equal(sw.wp, w)
    np.testing.assert_array_equal(sw.speed, s)
