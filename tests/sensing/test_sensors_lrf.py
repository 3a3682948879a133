"""Laser range finder: surface range by ray test, H20 noise figures, limits and blocking."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest
from scipy import stats

from testbed.errors import ConfigError
from testbed.sensing.lrf import LaserRangeFinder, LrfConfig
from testbed.sim.world import World, WorldConfig

Z99 = stats.norm.ppf(0.995)


def _sphere(world: World, pos, radius: float, owner: str) -> int:
    col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=world.client)
    body = pb.createMultiBody(0.0, col, basePosition=list(pos), physicsClientId=world.client)
    world.claim_body(body, owner)
    return body


@pytest.fixture
def world():
    with World(WorldConfig(ground_plane=False)) as w:
        yield w


def test_range_noise_matches_the_h20_figure(world):
    obs = _sphere(world, (0, 0, 15), 0.45, "m300")
    _sphere(world, (40, 30, 15), 0.6, "zf1200")  # centre at 50 m → surface at 49.4 m
    cfg = LrfConfig()
    lrf = LaserRangeFinder(cfg, "m300", obs, np.random.default_rng(1))
    n = 4000
    shots = [lrf.measure_towards(world, 0.0, np.array([0, 0, 15.0]), np.array([40, 30, 15.0]),
                                 "zf1200") for _ in range(n)]
    assert all(s.hit == "zf1200" and s.target == "zf1200" for s in shots)
    assert shots[0].true_range_m == pytest.approx(49.4, abs=1e-3)
    r = np.array([s.range_m for s in shots])
    sigma = (0.2 + 0.0015 * 49.4) / 1.96  # ±(0.2 m + 0.15 %·D) read as a 95 % bound
    assert abs(r.mean() - 49.4) < Z99 * sigma / math.sqrt(n)
    assert abs(r.std(ddof=1) - sigma) < Z99 * sigma / math.sqrt(2 * (n - 1))


def test_no_return_below_minimum_or_without_hit_and_blocking_reported(world):
    obs = _sphere(world, (0, 0, 15), 0.45, "m300")
    _sphere(world, (2, 0, 15), 0.3, "close")  # surface at 1.7 m < 3 m minimum
    _sphere(world, (0, 20, 15), 0.5, "target")
    _sphere(world, (0, 10, 15), 0.5, "blocker")
    lrf = LaserRangeFinder(LrfConfig(), "m300", obs, np.random.default_rng(2))
    o = np.array([0, 0, 15.0])
    close = lrf.measure_along(world, 0.0, o, np.array([1.0, 0, 0]))
    assert math.isnan(close.range_m) and close.hit == "close"
    sky = lrf.measure_along(world, 0.0, o, np.array([0, 0, 1.0]))
    assert math.isnan(sky.range_m) and sky.hit is None and math.isnan(sky.true_range_m)
    blocked = lrf.measure_towards(world, 0.0, o, np.array([0, 20, 15.0]), "target")
    assert blocked.hit == "blocker" and blocked.true_range_m == pytest.approx(9.5, abs=1e-3)


def test_config_errors():
    with pytest.raises(ConfigError, match="min_range_m"):
        LrfConfig(min_range_m=5000.0)
    with pytest.raises(ConfigError, match="bound_sigma_factor"):
        LrfConfig(bound_sigma_factor=0.0)


@pytest.mark.parametrize("origin, direction, what", [
    ((0.0, math.nan, 15.0), (1.0, 0.0, 0.0), "origin"),
    ((0.0, 0.0, math.inf), (1.0, 0.0, 0.0), "origin"),
    ((0.0, 0.0), (1.0, 0.0, 0.0), "origin"),
    ((0.0, 0.0, 15.0), (math.nan, 0.0, 0.0), "direction"),
    ((0.0, 0.0, 15.0), (0.0, 0.0, 0.0), "direction"),
    ((0.0, 0.0, 15.0), (1.0, 0.0), "direction"),
])
def test_measure_along_refuses_a_bad_origin_or_direction(world, origin, direction, what):
    """Both inputs are checked (the origin used to be named in the message but never checked:
    a NaN origin reached the ray test)."""
    lrf = LaserRangeFinder(LrfConfig(), "m300", None, np.random.default_rng(0))
    with pytest.raises(ConfigError, match=what):
        lrf.measure_along(world, 0.0, np.array(origin), np.array(direction))
    with pytest.raises(ConfigError, match=r"origin|direction|target_position"):
        lrf.measure_towards(world, 0.0, np.array([0.0, 0.0, 15.0]), np.array(origin), "zf1200")
