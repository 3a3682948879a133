"""Fly a scenario trial in a fresh world and record ground truth and tracking quality.

One trial = one :class:`~testbed.sim.world.World` seeded from ``(run seed, trial index)``, the
trial's
vehicles on their trajectories, stepped for the trial's duration. Observers (camera, sensors) attach
as epoch tasks through :class:`~testbed.experiments.clock.EpochClock`, so this module is the shared
core of ``fly`` and ``replay``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pybullet as pb

from testbed.experiments.clock import EpochClock
from testbed.sim.state import VehicleState
from testbed.sim.trajectories import ScenarioTrial
from testbed.sim.vehicle import Vehicle
from testbed.sim.world import World, WorldConfig

TRUTH_COLUMNS = ["trial", "t", "vehicle", "x", "y", "z", "vx", "vy", "vz", "qx", "qy", "qz", "qw"]


@dataclasses.dataclass
class VehicleTrack:
    """Ground truth of one vehicle sampled at the truth rate, with its setpoints."""

    times: list[float] = dataclasses.field(default_factory=list)
    states: list[VehicleState] = dataclasses.field(default_factory=list)
    setpoints: list[np.ndarray] = dataclasses.field(default_factory=list)

    def position_errors(self) -> np.ndarray:
        """(T,) distance between true and setpoint position, m."""
        p = np.array([s.position for s in self.states])
        r = np.array(self.setpoints)
        return np.linalg.norm(p - r, axis=1)

    def max_tilt_deg(self) -> float:
        """Largest angle between the body z axis and the vertical over the trial, degrees."""
        tilts = [np.degrees(np.arccos(np.clip(s.rotation.apply([0, 0, 1.0])[2], -1, 1)))
                 for s in self.states]
        return float(max(tilts))


@dataclasses.dataclass
class TrialFlight:
    """Result of flying one trial."""

    trial: ScenarioTrial
    tracks: dict[str, VehicleTrack]
    sim_s: float

    def truth_rows(self) -> list[list]:
        rows = []
        for name, tr in self.tracks.items():
            for s in tr.states:
                rows.append([self.trial.index, round(s.t, 6), name, *map(float, s.position),
                             *map(float, s.velocity), *map(float, s.quaternion)])
        rows.sort(key=lambda r: (r[1], r[2]))
        return rows

    def summary(self) -> dict[str, dict[str, float]]:
        """Per vehicle: RMS and max position error vs. the trajectory (m), max tilt (deg),
        minimum height (m)."""
        out = {}
        for name, tr in self.tracks.items():
            e = tr.position_errors()
            out[name] = {
                "rms_error_m": float(np.sqrt(np.mean(e**2))),
                "max_error_m": float(e.max()),
                "max_tilt_deg": tr.max_tilt_deg(),
                "min_height_m": float(min(s.position[2] for s in tr.states)),
            }
        return out


def build_world(trial: ScenarioTrial, config: WorldConfig | None = None) -> tuple[World, dict]:
    """A fresh world seeded from ``(trial.seed, trial.index)`` with the trial's vehicles, which
    do not collide with each other (:func:`disable_vehicle_contacts`)."""
    seed = int(np.random.SeedSequence((trial.seed, trial.index)).generate_state(1)[0])
    world = World(config, seed=seed)
    vehicles = {v.name: Vehicle(world, v.airframe, v.name, v.position, v.yaw, v.trajectory)
                for v in trial.vehicles}
    disable_vehicle_contacts(world, [v.body_id for v in vehicles.values()])
    return world, vehicles


def disable_vehicle_contacts(world: World, body_ids: list[int]) -> None:
    """No contact between any two of ``body_ids`` (single-link bodies): vehicles on crossing or
    shared paths pass through each other instead of knocking each other off course. Ray casts
    ignore collision filters, so the sensors still see every body."""
    for i, a in enumerate(body_ids):
        for b in body_ids[i + 1:]:
            pb.setCollisionFilterPair(a, b, -1, -1, 0, physicsClientId=world.client)


def fly_trial(
    trial: ScenarioTrial,
    truth_hz: float = 30.0,
    config: WorldConfig | None = None,
    attach: Callable[[World, dict[str, Vehicle], EpochClock], None] | None = None,
    progress: Callable[[float], None] | None = None,
) -> TrialFlight:
    """Fly ``trial`` to the end of its trajectories and return the sampled ground truth.

    ``attach(world, vehicles, clock)`` may register observer tasks (camera, sensors) on the clock
    before the flight starts; ``progress(dt)`` is called with each truth epoch's sim-time step.
    """
    world, vehicles = build_world(trial, config)
    try:
        clock = EpochClock(world)
        tracks = {name: VehicleTrack() for name in vehicles}
        last = [0.0]

        def record(t: float) -> None:
            for name, v in vehicles.items():
                st = v.state()
                tr = tracks[name]
                tr.times.append(t)
                tr.states.append(st)
                tr.setpoints.append(np.asarray(v.trajectory.sample(t).position, float))
            if progress is not None:
                progress(t - last[0])
                last[0] = t

        clock.every(1.0 / truth_hz, record, name="truth")
        if attach is not None:
            attach(world, vehicles, clock)
        clock.run(trial.duration)
        return TrialFlight(trial, tracks, world.time)
    finally:
        world.close()
