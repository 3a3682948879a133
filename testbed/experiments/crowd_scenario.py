"""The crowd scenario: one hovering observer and N targets of mixed airframes in front of it.

Geometry (world ENU, m). The observer, an M300 with the H20-like gimbal camera, hovers at
``(0, 0, observer_height)`` facing east. The targets fly random waypoints in the box
``x ∈ [near, near + depth]``, ``y ∈ [−width/2, width/2]``, ``z`` within ``±height/2`` of the
observer's height — by default 15–75 m ahead, 60 m wide, 20 m tall. Why this box and not the
swarm's 600 m one: the shipped detector was trained on targets 3–80 m away (its model card), so
the far face stays near 80 m (corner ≈ 81 m); at 15 m the nearest targets still fit the H20's
70.5° horizontal field of view in pairs; the box's mean spacing for 8 targets (≈ 21 m, the cube
root of 72 000/8 m³) lets legs cross within seconds, and its width about matches the view's
(64 m at mid depth), so the camera sees most of the crowd at once.

Legs: waypoints uniform in the box and speeds uniform in [v_min, v_max] (default 2–6 m/s,
multirotors manoeuvring near each other) from :class:`~testbed.swarm.mobility.WaypointDraws`,
one seeded stream per target, joined into a smooth quintic path
(:class:`~testbed.sim.trajectories.WaypointTrajectory`) that the target follows kinematically
(:class:`~testbed.sim.kinematic.KinematicPath`: no flight controller for N bodies; attitude by
differential flatness, heading along the velocity). Airframes alternate quad (M300-like, grey),
hex (ZF-F1200-like, black): several targets of each type and colour look alike.

D-IDs: the observer ``10.0.0.1``, target ``k`` (named ``t01``, ``t02``, …) ``10.0.0.(k+1)``.

:func:`crossing_trial` is a scripted scene: two quads cross in front of the observer, the
nearer one passing over the farther one in the image (the occlusion test).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from testbed.errors import ConfigError
from testbed.sim.kinematic import KinematicPath
from testbed.sim.setpoints import HoldSetpoint
from testbed.sim.trajectories import ScenarioVehicle, WaypointTrajectory
from testbed.swarm.mobility import WaypointDraws

OBSERVER = "obs"
OBSERVER_AIRFRAME = "m300"
#: target airframes in turn: quad (M300-like, grey), hex (ZF-F1200-like, black)
AIRFRAMES = ("m300", "zf_f1200")
#: the most targets the D-ID scheme 10.0.0.(k+1) holds
MAX_TARGETS = 250
LAYOUTS = ("front", "around")


@dataclasses.dataclass(frozen=True)
class CrowdScenarioConfig:
    """The scenario's geometry and motion (module docstring for the defaults' reasons).

    ``targets``: N; ``duration`` s; ``observer_height`` m; ``near``, ``depth``, ``width``,
    ``height`` m: the box; ``v_min``, ``v_max`` m/s: leg speeds. ``layout``: ``"front"`` (the
    box ahead of the observer, for its gimbal camera) or ``"around"`` (a box of
    2·depth × 2·depth × height centred on the observer, for an omnidirectional rig: targets
    behind it, beside it, passing close)."""

    targets: int = 8
    duration: float = 30.0
    observer_height: float = 30.0
    near: float = 15.0
    depth: float = 60.0
    width: float = 60.0
    height: float = 20.0
    v_min: float = 2.0
    v_max: float = 6.0
    layout: str = "front"

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ConfigError(f"crowd layout {self.layout!r}: choose one of {', '.join(LAYOUTS)}")
        if isinstance(self.targets, bool) or not 1 <= int(self.targets) <= MAX_TARGETS:
            raise ConfigError(f"--targets must be in 1..{MAX_TARGETS}, got {self.targets}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ConfigError(f"--duration must be > 0 s, got {self.duration}")
        for name in ("near", "depth", "width", "height"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"crowd box: {name} must be > 0 m, got {v}")
        if self.observer_height - self.height / 2 < 2.0:
            raise ConfigError("crowd box: its floor must be >= 2 m above the ground, got "
                              f"{self.observer_height - self.height / 2} m")
        if not (math.isfinite(self.v_min) and 0 < self.v_min <= self.v_max
                and math.isfinite(self.v_max)):
            raise ConfigError(f"crowd speeds: need 0 < v_min <= v_max, got {self.v_min}, "
                              f"{self.v_max} m/s")

    @property
    def corner(self) -> np.ndarray:
        """The box's lowest corner (3,) ENU m."""
        z = self.observer_height - self.height / 2
        if self.layout == "around":
            return np.array([-self.depth, -self.depth, z])
        return np.array([self.near, -self.width / 2, z])

    @property
    def size(self) -> np.ndarray:
        """The box's edge lengths (3,) m."""
        if self.layout == "around":
            return np.array([2 * self.depth, 2 * self.depth, self.height])
        return np.array([self.depth, self.width, self.height])


@dataclasses.dataclass(frozen=True)
class CrowdTrial:
    """One trial: ``index``, run ``seed``, the ``vehicles`` (observer first), ``duration`` s and
    each vehicle's D-ID. What :func:`testbed.experiments.flight.build_world` reads."""

    index: int
    seed: int
    vehicles: tuple[ScenarioVehicle, ...]
    duration: float
    d_ids: dict[str, str]
    observer: str = OBSERVER

    @property
    def targets(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.vehicles if v.name != self.observer)

    def airframe(self, name: str) -> str:
        return next(v.airframe for v in self.vehicles if v.name == name)


def target_name(k: int) -> str:
    """Name of target ``k`` (1-based)."""
    return f"t{k:02d}"


def d_id_of(k: int) -> str:
    """D-ID of vehicle ``k`` (0: the observer, k ≥ 1: target k)."""
    return f"10.0.0.{k + 1}"


def _observer(duration: float, height: float) -> ScenarioVehicle:
    pos = np.array([0.0, 0.0, height])
    return ScenarioVehicle(OBSERVER, OBSERVER_AIRFRAME, pos, 0.0,
                           HoldSetpoint(tuple(pos), 0.0, duration))


def random_legs(draws: WaypointDraws, corner: np.ndarray, duration: float) -> WaypointTrajectory:
    """A smooth path through waypoints of ``draws`` (shifted by ``corner``) lasting at least
    ``duration`` s (each leg takes its chord at its drawn speed)."""
    points, speeds, t = [corner + draws.points(1)[0]], [], 0.0
    while t < duration:
        nxt = corner + draws.points(1)[0]
        v = float(draws.speeds(1)[0])
        t += float(np.linalg.norm(nxt - points[-1])) / v
        points.append(nxt)
        speeds.append(v)
    return WaypointTrajectory(np.array(points), speeds=speeds)


def crowd_trial(index: int, seed: int, config: CrowdScenarioConfig | None = None) -> CrowdTrial:
    """Trial ``index`` of run ``seed``: target k's legs from ``default_rng((seed, index, k))``,
    so a target's path does not depend on how many others fly."""
    cfg = config or CrowdScenarioConfig()
    if index < 0:
        raise ConfigError(f"crowd scenario: trial index must be >= 0, got {index}")
    vehicles = [_observer(cfg.duration, cfg.observer_height)]
    for k in range(1, cfg.targets + 1):
        draws = WaypointDraws(np.random.default_rng((int(seed), int(index), k)), cfg.size,
                              cfg.v_min, cfg.v_max)
        path = random_legs(draws, cfg.corner, cfg.duration)
        start = path.sample(0.0).position
        vehicles.append(ScenarioVehicle(target_name(k), AIRFRAMES[(k - 1) % len(AIRFRAMES)],
                                        start, 0.0, KinematicPath(path)))
    return _trial(index, seed, vehicles, cfg.duration)


def _trial(index: int, seed: int, vehicles: list[ScenarioVehicle], duration: float
           ) -> CrowdTrial:
    names = [v.name for v in vehicles]
    return CrowdTrial(index, int(seed), tuple(vehicles), float(duration),
                      {n: d_id_of(k) for k, n in enumerate(names)})


def crossing_trial(index: int = 0, seed: int = 0, *, distance: float = 12.0, gap: float = 3.0,
                   half_span: float = 5.0, drop: float = 2.0, duration: float = 8.0,
                   airframe: str = "zf_f1200") -> CrowdTrial:
    """Two targets of one ``airframe`` cross in front of the observer (hovering at 20 m):
    ``t01`` flies from y = −``half_span`` to +``half_span`` at ``distance`` m ahead and ``drop``
    m below the observer, ``t02`` the other way ``gap`` m farther on the same line of sight (its
    drop scaled by the range), both rest to rest in ``duration`` s, so they pass each other —
    ``t01`` hiding ``t02`` — at half time, in the middle of the image, seen 9.5° from above
    by default (the detector's training views span ±35°)."""
    h = 20.0
    vehicles = [_observer(duration, h)]
    far = distance + gap
    for k, (x, y0) in enumerate(((distance, -half_span), (far, half_span)), start=1):
        z = h - drop * x / distance
        path = WaypointTrajectory([[x, y0, z], [x, -y0, z]], times=[0.0, duration])
        vehicles.append(ScenarioVehicle(target_name(k), airframe, np.array([x, y0, z]), 0.0,
                                        KinematicPath(path)))
    return _trial(index, seed, vehicles, duration)


def crossing_aim(distance: float = 12.0, gap: float = 3.0, drop: float = 2.0) -> np.ndarray:
    """Where :func:`crossing_trial`'s targets cross (ENU m): the gimbal's first aim."""
    x = distance + gap / 2
    return np.array([x, 0.0, 20.0 - drop * x / distance])
