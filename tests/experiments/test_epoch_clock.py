"""EpochClock fires each task on its own grid of whole physics steps, without drift."""

from __future__ import annotations

import pytest

from testbed.errors import ConfigError
from testbed.experiments.clock import EpochClock
from testbed.sim.world import World, WorldConfig


def test_rates_and_times():
    with World(WorldConfig(ground_plane=False)) as world:
        clock = EpochClock(world)
        fired: dict[str, list[float]] = {"cam": [], "radar": [], "odd": []}
        clock.every(1 / 30, fired["cam"].append, "cam")
        clock.every(0.1, fired["radar"].append, "radar", phase=0.05)
        clock.every(0.3, fired["odd"].append, "odd")
        clock.run(10.0)
        assert world.step_count == 2400
    # 30 Hz over [0, 10] s inclusive: 301 epochs, each on k/30 rounded to a 1/240 step
    assert len(fired["cam"]) == 301
    assert all(abs(t - k / 30) <= 0.5 / 240 + 1e-12 for k, t in enumerate(fired["cam"]))
    assert fired["radar"][0] == pytest.approx(0.05) and len(fired["radar"]) == 100
    assert len(fired["odd"]) == 34 and fired["odd"][-1] == pytest.approx(9.9)


def test_bad_period():
    with World(WorldConfig(ground_plane=False)) as world, pytest.raises(ConfigError):
        EpochClock(world).every(0.0, print, "zero")
