"""Recorded flights (CSV, one file per vehicle) as replay trials.

The first file is the M300 (observer), the second the ZF-F1200; each becomes the vehicle's
trajectory (:func:`testbed.sim.trajectories.load_csv_trajectory`), and the vehicles start where
their recordings start. The same flights are flown ``trials`` times; trial ``i`` draws its sensor
noise and calibration error from ``(seed, i)``, so the repetitions differ in noise only.
"""

from __future__ import annotations

from collections.abc import Sequence

from testbed.errors import ConfigError
from testbed.sim.trajectories import ScenarioTrial, ScenarioVehicle, load_csv_trajectory

VEHICLES = (("m300", "m300"), ("zf_f1200", "zf_f1200"))


def recorded_trials(paths: Sequence[str], trials: int, seed: int) -> list[ScenarioTrial]:
    """``trials`` trials replaying the recorded flights in ``paths`` (M300 first, then ZF)."""
    if len(paths) != 2:
        raise ConfigError(f"--trajectory takes two CSV files (M300, ZF-F1200), got {len(paths)}")
    vehicles = []
    for (name, airframe), path in zip(VEHICLES, paths, strict=True):
        ref = load_csv_trajectory(path)
        p0 = ref.sample(0.0)
        vehicles.append(ScenarioVehicle(name, airframe, p0.position, p0.yaw, ref))
    heading = vehicles[0].yaw
    return [ScenarioTrial(i, int(seed), heading, tuple(vehicles), motion_start=0.0)
            for i in range(trials)]
