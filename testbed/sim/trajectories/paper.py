"""The paper's real-world scenario (§IV-A): an M300 and a ZF-F1200 climbing forward together.

Paper: "M300 and ZF-F1200 hover at a height of 15 m and 10 m respectively, and the latter is 8 m
horizontally behind the former. Then we let them move towards the positive direction of M300 at
2 m/s and 2.5 m/s and ascend vertically at 2 m/s and 2.5 m/s respectively within 10 s. The above
trajectory is repeated 10 times with different initial locations."

What this module changes, and why: the paper gives constant velocities that start and stop
instantly, which no multirotor can fly. Each vehicle's trajectory here is

1. a hover of ``hover_time`` s at the start point (lets the controller settle after spawn),
2. a velocity ramp of ``ramp_time`` s from rest to the paper's velocity, shaped by the quintic
   smootherstep (acceleration and jerk continuous, zero at the ends),
3. cruise at the paper's velocity,
4. a mirror-image ramp back to rest, then a hover at the end point (held forever).

The ramps are *centred* on the paper's start and stop instants, which are ``motion_time`` = 10 s
apart. Because the ramp is symmetric, the distance lost in the ramp-up half before the paper's
start equals the distance gained before it, so the vehicle ends exactly where the paper's constant
velocity puts it: the final hover point is start + velocity × 10 s. With the defaults the M300
ends at 35 m height 20 m forward, the ZF-F1200 at 35 m height 25 m forward, i.e. 3 m behind it at
the same height. What differs from the paper: during the ±ramp_time/2 around the start and stop
instants the velocity is below (before) / above (after) the paper's step profile; the peak
acceleration is |v|·15/(8·ramp_time) (3.3 m/s² for the ZF-F1200 with the 2 s default).

Initial locations (not given by the paper; an assumption): each trial draws the M300's horizontal
position uniformly in the square [−area_half_width, area_half_width]² m around the world origin and
its heading uniformly in [−π, π). The ZF-F1200 starts 8 m behind along that heading. Both face the
M300's heading throughout. Trial ``i`` of seed ``s`` draws from
``numpy.random.default_rng((s, i))``, so each trial is reproducible on its own and independent
of how many other trials are made.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from testbed.errors import ConfigError
from testbed.sim.setpoints import Setpoint, Trajectory
from testbed.sim.trajectories.profiles import smootherstep, smootherstep_integral


@dataclasses.dataclass(frozen=True)
class RampedVelocityTrajectory:
    """Rest → smooth ramp → constant velocity → smooth ramp → rest, along a straight line.

    Parameters (SI): ``start`` (3,) ENU m; ``velocity`` (3,) ENU m/s, the cruise velocity;
    ``ramp_start`` s, when the ramp-up begins (hover before); ``ramp_time`` s, the length of each
    ramp; ``cruise_time`` s, the time between the centres of the two ramps (≥ ramp_time): the
    displacement from start to end is exactly ``velocity × cruise_time``; ``yaw`` rad, constant.
    """

    start: tuple[float, float, float]
    velocity: tuple[float, float, float]
    ramp_start: float
    ramp_time: float
    cruise_time: float
    yaw: float = 0.0

    def __post_init__(self) -> None:
        if not self.ramp_start >= 0:
            raise ConfigError(f"ramp_start must be >= 0 s, got {self.ramp_start}")
        if not self.ramp_time > 0:
            raise ConfigError(f"ramp_time must be > 0 s, got {self.ramp_time}")
        if not self.cruise_time >= self.ramp_time:
            raise ConfigError(
                f"cruise_time ({self.cruise_time} s) must be >= ramp_time ({self.ramp_time} s)"
            )

    @property
    def duration(self) -> float:
        """End of the ramp-down (s); the end point is held after it."""
        return self.ramp_start + self.cruise_time + self.ramp_time

    @property
    def end(self) -> np.ndarray:
        """Final hover point (3,) m: start + velocity × cruise_time."""
        return np.asarray(self.start, float) + np.asarray(self.velocity, float) * self.cruise_time

    def sample(self, t: float) -> Setpoint:
        p0 = np.asarray(self.start, dtype=float)
        v = np.asarray(self.velocity, dtype=float)
        T = self.ramp_time
        down = self.ramp_start + self.cruise_time  # start of the ramp-down
        t = float(t)
        if t <= self.ramp_start:
            return Setpoint(p0, np.zeros(3), np.zeros(3), self.yaw)
        if t < self.ramp_start + T:
            tau = (t - self.ramp_start) / T
            s, ds, _ = smootherstep(tau)
            pos = p0 + v * T * float(smootherstep_integral(tau))
            return Setpoint(pos, v * float(s), v * float(ds) / T, self.yaw)
        if t < down:
            pos = p0 + v * (T / 2.0 + (t - self.ramp_start - T))
            return Setpoint(pos, v.copy(), np.zeros(3), self.yaw)
        if t < down + T:
            tau = (t - down) / T
            s, ds, _ = smootherstep(tau)
            gained = tau - float(smootherstep_integral(tau))
            pos = p0 + v * (self.cruise_time - T / 2.0) + v * T * gained
            return Setpoint(pos, v * (1.0 - float(s)), -v * float(ds) / T, self.yaw)
        return Setpoint(self.end, np.zeros(3), np.zeros(3), self.yaw)


@dataclasses.dataclass(frozen=True)
class PaperScenarioConfig:
    """Parameters of the scenario. Paper values (§IV-A) unless marked as an assumption."""

    m300_height: float = 15.0  # m, paper
    zf_height: float = 10.0  # m, paper
    zf_behind: float = 8.0  # m horizontally behind the M300, paper
    m300_speed: float = 2.0  # m/s forward, paper
    m300_climb: float = 2.0  # m/s up, paper
    zf_speed: float = 2.5  # m/s forward, paper
    zf_climb: float = 2.5  # m/s up, paper
    motion_time: float = 10.0  # s, paper
    hover_time: float = 2.0  # s of hover before the ramp-up begins; assumption
    ramp_time: float = 2.0  # s per velocity ramp, centred on the paper's start/stop; assumption
    area_half_width: float = 50.0  # m, initial M300 x, y uniform in ±this; assumption

    def __post_init__(self) -> None:
        for name in ("m300_height", "zf_height", "motion_time", "ramp_time"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"paper scenario: {name} must be > 0, got {getattr(self, name)}")
        for name in ("zf_behind", "hover_time", "area_half_width"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"paper scenario: {name} must be >= 0, got {getattr(self, name)}")
        if self.ramp_time > self.motion_time:
            raise ConfigError(
                f"paper scenario: ramp_time ({self.ramp_time} s) exceeds motion_time "
                f"({self.motion_time} s)"
            )


@dataclasses.dataclass(frozen=True)
class ScenarioVehicle:
    """One vehicle of a trial: participant ``name``, ``airframe`` (``load_airframe`` name), initial
    ``position`` (3,) ENU m, ``yaw`` rad (CCW from east) and its ``trajectory``."""

    name: str
    airframe: str
    position: np.ndarray
    yaw: float
    trajectory: Trajectory


@dataclasses.dataclass(frozen=True)
class ScenarioTrial:
    """One repetition: ``index``, the run ``seed``, the drawn ``heading`` (rad) and the vehicles.

    ``motion_start`` is the paper's t = 0 of the motion (the centre of the ramp-up) in trajectory
    time; ``duration`` the time until every trajectory is back at rest.
    """

    index: int
    seed: int
    heading: float
    vehicles: tuple[ScenarioVehicle, ...]
    motion_start: float

    @property
    def duration(self) -> float:
        return max(v.trajectory.duration for v in self.vehicles)

    def vehicle(self, name: str) -> ScenarioVehicle:
        """The vehicle called ``name`` (``"m300"`` or ``"zf_f1200"``)."""
        for v in self.vehicles:
            if v.name == name:
                return v
        raise ConfigError(f"trial {self.index}: no vehicle named {name!r}")


def paper_trial(
    index: int, seed: int = 0, config: PaperScenarioConfig | None = None
) -> ScenarioTrial:
    """Trial ``index`` of the scenario for run ``seed``, drawn from ``default_rng((seed, index))``.

    The draw uses nothing but ``(seed, index)``, so trial 7 is the same whether 1 or 10 are made.
    """
    cfg = config or PaperScenarioConfig()
    if index < 0:
        raise ConfigError(f"paper scenario: trial index must be >= 0, got {index}")
    rng = np.random.default_rng((int(seed), int(index)))
    xy = rng.uniform(-cfg.area_half_width, cfg.area_half_width, size=2)
    heading = float(rng.uniform(-np.pi, np.pi))
    fwd = np.array([np.cos(heading), np.sin(heading), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    m300_start = np.array([xy[0], xy[1], cfg.m300_height])
    zf_start = m300_start - cfg.zf_behind * fwd
    zf_start[2] = cfg.zf_height
    vehicles = []
    for name, airframe, start, speed, climb in (
        ("m300", "m300", m300_start, cfg.m300_speed, cfg.m300_climb),
        ("zf_f1200", "zf_f1200", zf_start, cfg.zf_speed, cfg.zf_climb),
    ):
        ref = RampedVelocityTrajectory(
            start=tuple(start),
            velocity=tuple(speed * fwd + climb * up),
            ramp_start=cfg.hover_time,
            ramp_time=cfg.ramp_time,
            cruise_time=cfg.motion_time,
            yaw=heading,
        )
        vehicles.append(ScenarioVehicle(name, airframe, start.copy(), heading, ref))
    return ScenarioTrial(index, int(seed), heading, tuple(vehicles),
                         motion_start=cfg.hover_time + cfg.ramp_time / 2.0)


def paper_scenario(
    trials: int = 10, seed: int = 0, config: PaperScenarioConfig | None = None
) -> list[ScenarioTrial]:
    """The paper's ``trials`` repetitions (10 in the paper) for run ``seed``."""
    if trials < 1:
        raise ConfigError(f"paper scenario: trials must be >= 1, got {trials}")
    return [paper_trial(i, seed, config) for i in range(trials)]
