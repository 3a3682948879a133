"""Recorded flights (one log per vehicle) as replay trials.

The first log is the M300 (observer), the second the ZF-F1200. Each log's samples become what its
vehicle follows, in one of two ways (:class:`RecordedOptions`):

- ``follow="flown"``: the airframe's controller flies the shaped trajectory — by default a
  smoothing spline with λ chosen by GCV (``smoothing="auto"``), since an exact spline through
  noisy samples asks for accelerations no airframe has.
- ``follow="kinematic"``: the body is placed on the path every physics step
  (:class:`testbed.sim.kinematic.KinematicVehicle`); the path is the exact interpolant by default,
  its attitude the log's or, by flatness, that of the GCV-shaped trajectory.

Each vehicle's trajectory is checked against its airframe's limits
(:func:`testbed.sim.trajectories.recorded.check_limits`); the plan keeps the recorded samples for
the fidelity report. The logs share one clock: a log that starts later holds its first point until
then. The same flights are flown ``trials`` times; trial ``i`` draws its sensor noise and
calibration error from ``(seed, i)``, so the repetitions differ in noise only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from testbed.errors import ConfigError
from testbed.experiments.replay_fidelity import FIDELITY_THRESHOLD_M
from testbed.io.geodesy import GeodeticOrigin
from testbed.sim.airframe import load_airframe
from testbed.sim.kinematic import AttitudeSeries, KinematicPath
from testbed.sim.setpoints import Setpoint, Trajectory
from testbed.sim.trajectories import ScenarioTrial, ScenarioVehicle
from testbed.sim.trajectories.importers import FlightLog, load_flight_logs
from testbed.sim.trajectories.recorded import (
    AUTO,
    FlightLimits,
    LimitCheck,
    RecordedTrajectory,
    Smoothing,
    check_limits,
    shape_to_limits,
    smoothing_mode,
)

VEHICLES = (("m300", "m300"), ("zf_f1200", "zf_f1200"))
FOLLOW_MODES = ("flown", "kinematic")


class FollowModeError(ConfigError):
    """``follow`` is not one of :data:`FOLLOW_MODES`."""


def default_smoothing(follow: str) -> Smoothing:
    """The shaping a follow mode uses unless told: GCV when flown, the exact path when placed."""
    return AUTO if follow == "flown" else None


@dataclasses.dataclass(frozen=True)
class RecordedOptions:
    """How recorded logs are read and followed. ``fmt``, ``origin``, ``align``: as
    :func:`testbed.sim.trajectories.importers.load_flight_logs`; ``smoothing``: as
    :class:`~testbed.sim.trajectories.recorded.RecordedTrajectory`."""

    follow: str = "flown"
    smoothing: Smoothing = AUTO
    fmt: str = "auto"
    origin: GeodeticOrigin | None = None
    align: str = "start"

    def __post_init__(self) -> None:
        if self.follow not in FOLLOW_MODES:
            raise FollowModeError(f"--follow: {self.follow!r} is not one of "
                                  f"{', '.join(FOLLOW_MODES)}")
        smoothing_mode(self.smoothing)


@dataclasses.dataclass(frozen=True)
class Delayed:
    """``inner`` started ``delay`` s late: before that it holds its first point at rest."""

    inner: RecordedTrajectory
    delay: float

    @property
    def duration(self) -> float:
        return self.delay + self.inner.duration

    def sample(self, t: float) -> Setpoint:
        return self.inner.sample(float(t) - self.delay)

    @property
    def initial_velocity(self) -> np.ndarray:
        """(3,) ENU m/s at t = 0: the recording's own when it starts at once (a log cut from a
        flight starts moving), else at rest."""
        if self.delay > 0:
            return np.zeros(3)
        return self.inner.derivative_at(np.array([0.0]), 1)[0]


@dataclasses.dataclass(frozen=True)
class VehicleShaping:
    """One vehicle's trajectory: its ``source`` file, the smoothing used (``mode``: none, auto or
    lambda; ``lambdas`` per axis), the limit check of what it follows, and the recorded samples
    (``sample_times`` on the run's clock, ``samples`` (N, 3) ENU m) for the fidelity report."""

    source: str
    follow: str
    mode: str
    lambdas: tuple[float, ...] | None
    check: LimitCheck
    sample_times: np.ndarray
    samples: np.ndarray


@dataclasses.dataclass(frozen=True)
class RecordedPlan:
    """The trials, each vehicle's :class:`VehicleShaping`, and the world's geodetic origin (None:
    the default)."""

    trials: list[ScenarioTrial]
    shaping: dict[str, VehicleShaping]
    origin: GeodeticOrigin | None


def load_logs(paths: Sequence[str], opts: RecordedOptions
              ) -> tuple[list[FlightLog], GeodeticOrigin | None]:
    """The logs in ``paths`` placed and aligned on one clock, and the geodetic origin of their
    ENU frame (:func:`~testbed.sim.trajectories.importers.load_flight_logs`)."""
    return load_flight_logs(list(paths), fmt=opts.fmt, origin=opts.origin, align=opts.align)


def _follow(log: FlightLog, opts: RecordedOptions, delay: float,
            limits: FlightLimits) -> tuple[Trajectory, RecordedTrajectory, LimitCheck]:
    """What the vehicle follows, the trajectory that the limit check judges, and the check. A
    flown GCV trajectory has its λ raised towards the airframe's ``limits``
    (:func:`~testbed.sim.trajectories.recorded.shape_to_limits`)."""
    t = np.asarray(log.times, float)
    ref = RecordedTrajectory(t, log.positions, log.yaws, t0=float(t[0]),
                             smoothing=opts.smoothing, source=str(log.source))
    if opts.follow == "flown":
        ref, check = shape_to_limits(ref, limits, FIDELITY_THRESHOLD_M)
        return Delayed(ref, delay), ref, check
    tilt = ref if ref.mode != "none" else RecordedTrajectory(
        t, log.positions, log.yaws, t0=float(t[0]), smoothing=AUTO, source=str(log.source))
    series = None if log.attitudes is None else AttitudeSeries(t - t[0] + delay, log.attitudes)
    return (KinematicPath(Delayed(ref, delay), Delayed(tilt, delay), series, ref.has_yaw), ref,
            check_limits(ref, limits))


def recorded_plan(paths: Sequence[str], trials: int, seed: int,
                  opts: RecordedOptions | None = None, gravity: float = 9.80665) -> RecordedPlan:
    """``trials`` trials replaying the logs in ``paths`` (M300 first, then ZF) with ``opts``."""
    opts = opts or RecordedOptions()
    if len(paths) != 2:
        raise ConfigError(f"--trajectory takes two files (M300, ZF-F1200), got {len(paths)}")
    logs, origin = load_logs(paths, opts)
    start = min(float(np.asarray(log.times)[0]) for log in logs)
    vehicles, shaping = [], {}
    for (name, airframe), log in zip(VEHICLES, logs, strict=True):
        t = np.asarray(log.times, float)
        limits = FlightLimits.of(load_airframe(airframe), gravity)
        follow, ref, check = _follow(log, opts, float(t[0]) - start, limits)
        shaping[name] = VehicleShaping(str(log.source), opts.follow, ref.mode, ref.lambdas, check,
                                       t - start, np.asarray(log.positions, float))
        p0 = follow.sample(0.0)
        vehicles.append(ScenarioVehicle(name, airframe, p0.position, p0.yaw, follow))
    heading = vehicles[0].yaw
    planned = [ScenarioTrial(i, int(seed), heading, tuple(vehicles), motion_start=0.0)
               for i in range(trials)]
    return RecordedPlan(planned, shaping, origin)


def recorded_trials(paths: Sequence[str], trials: int, seed: int,
                    opts: RecordedOptions | None = None) -> list[ScenarioTrial]:
    """The trials of :func:`recorded_plan`."""
    return recorded_plan(paths, trials, seed, opts).trials
