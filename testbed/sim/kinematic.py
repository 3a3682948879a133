"""A vehicle placed exactly on a recorded path every physics step, with no flight control.

:class:`KinematicVehicle` replays a recording as it was flown: after every physics step its body is
set (``resetBasePositionAndOrientation``, ``resetBaseVelocity``) to the path's pose at the world's
new time, so its ground truth *is* the recording and sensors, cameras and beacons read it through
the same :meth:`state` as a flying :class:`~testbed.sim.vehicle.Vehicle`. It joins the world as a
step participant and claims its body under its name, as a ``Vehicle`` does.

Attitude: from the recorded attitude (:class:`AttitudeSeries`) where the log has one; otherwise by
differential flatness (:func:`flat_attitude`): body z along ``a + g e_z`` with ``a`` the
acceleration of :attr:`KinematicPath.tilt_source`, body x toward the heading — the recorded yaw, or
else the horizontal velocity's heading (held while slower than :data:`HEADING_MIN_SPEED`). The
rotors report the hover speed (the renders show them spinning).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation, Slerp

from testbed.errors import ConfigError
from testbed.sim.airframe import Airframe, load_airframe
from testbed.sim.setpoints import Setpoint, Trajectory
from testbed.sim.state import VehicleState
from testbed.sim.world import World

#: below this horizontal speed (m/s) the velocity's heading is noise: the last heading is held
HEADING_MIN_SPEED = 0.5


def flat_attitude(acceleration: np.ndarray, yaw: float, gravity: float) -> Rotation:
    """Body→world attitude of a multirotor accelerating at ``acceleration`` (3,) ENU m/s² with
    heading ``yaw`` rad: thrust (body z) along ``a + g e_z``, body x as close to the heading as
    that allows (differential flatness)."""
    z = np.asarray(acceleration, float) + np.array([0.0, 0.0, gravity])
    norm = float(np.linalg.norm(z))
    z = z / norm if norm > 1e-9 else np.array([0.0, 0.0, 1.0])
    x_c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y = np.cross(z, x_c)
    ny = float(np.linalg.norm(y))
    if ny < 1e-9:  # thrust horizontal along the heading: any perpendicular will do
        y = np.cross(z, np.array([0.0, 0.0, 1.0]))
        ny = float(np.linalg.norm(y))
    y /= ny
    x = np.cross(y, z)
    return Rotation.from_matrix(np.column_stack([x, y, z]))


class AttitudeSeries:
    """Recorded attitudes: ``times`` (N,) s on the path's clock, ``quaternions`` (N, 4) xyzw
    body→ENU, interpolated by slerp and held beyond the ends."""

    def __init__(self, times: np.ndarray, quaternions: np.ndarray):
        self.times = np.asarray(times, float)
        q = np.asarray(quaternions, float)
        if q.shape != (self.times.size, 4) or self.times.size < 2:
            raise ConfigError(f"attitudes: need (N, 4) quaternions for N >= 2 times, got "
                              f"{q.shape} for {self.times.size}")
        self._slerp = Slerp(self.times, Rotation.from_quat(q))

    def at(self, t: float) -> Rotation:
        return self._slerp(min(max(float(t), self.times[0]), self.times[-1]))


@dataclasses.dataclass(frozen=True)
class KinematicPath:
    """What a :class:`KinematicVehicle` follows (a :class:`~testbed.sim.setpoints.Trajectory`).

    ``path``: positions and velocities (and the recorded yaw when ``recorded_yaw``);
    ``tilt_source``: the trajectory whose acceleration and velocity give the flatness attitude
    and the velocity heading (default: ``path``); ``attitudes``: the recorded attitude, used
    instead of flatness when given.
    """

    path: Trajectory
    tilt_source: Trajectory | None = None
    attitudes: AttitudeSeries | None = None
    recorded_yaw: bool = False

    @property
    def duration(self) -> float:
        return float(self.path.duration)

    def sample(self, t: float) -> Setpoint:
        return self.path.sample(t)


class KinematicVehicle:
    """A body of ``airframe`` in ``world`` under participant ``name``, placed on ``follow`` at
    every step (see the module docstring). The path's time 0 is the world time at construction."""

    def __init__(self, world: World, airframe: Airframe | str, name: str, follow: KinematicPath):
        if name in world:
            raise ConfigError(f"vehicle: a participant named {name!r} already exists")
        self.world, self.name, self.follow = world, name, follow
        self.airframe = airframe if isinstance(airframe, Airframe) else load_airframe(airframe)
        self._client = world.client
        self._t0 = world.time
        self._heading = self._initial_heading()
        self._last: tuple[float, Rotation] | None = None
        self.body_id = pb.loadURDF(str(self.airframe.urdf_path), [0.0, 0.0, 0.0],
                                   flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                   physicsClientId=self._client)
        self._place()
        world.claim_body(self.body_id, name)
        world.add(self)

    @property
    def trajectory(self) -> KinematicPath:
        return self.follow

    @property
    def rotor_speeds(self) -> np.ndarray:
        """(N,) rotor speeds: the hover speed on every rotor."""
        return np.full(self.airframe.n_rotors, self.airframe.hover_omega)

    def _initial_heading(self) -> float:
        """The first velocity heading of the recording (its yaw at 0 if it has one)."""
        src = self.follow.tilt_source or self.follow.path
        if self.follow.recorded_yaw:
            return float(self.follow.path.sample(0.0).yaw)
        for t in np.linspace(0.0, float(src.duration), 200):
            v = src.sample(float(t)).velocity
            if math.hypot(v[0], v[1]) >= HEADING_MIN_SPEED:
                return math.atan2(v[1], v[0])
        return float(self.follow.path.sample(0.0).yaw)

    def attitude_at(self, t: float) -> Rotation:
        """Body→world attitude at path time ``t`` (recorded, else from flatness)."""
        f = self.follow
        if f.attitudes is not None:
            return f.attitudes.at(t)
        src = (f.tilt_source or f.path).sample(t)
        if f.recorded_yaw:
            self._heading = float(f.path.sample(t).yaw)
        elif math.hypot(src.velocity[0], src.velocity[1]) >= HEADING_MIN_SPEED:
            self._heading = math.atan2(src.velocity[1], src.velocity[0])
        return flat_attitude(src.acceleration, self._heading, self.world.config.gravity)

    def _place(self) -> None:
        """Put the body on the path at the world's present time."""
        t = self.world.time - self._t0
        sp = self.follow.sample(t)
        rot = self.attitude_at(t)
        omega = np.zeros(3)
        if self._last is not None and t > self._last[0]:
            omega = (rot * self._last[1].inv()).as_rotvec() / (t - self._last[0])
        self._last = (t, rot)
        pb.resetBasePositionAndOrientation(self.body_id, np.asarray(sp.position, float).tolist(),
                                          rot.as_quat().tolist(), physicsClientId=self._client)
        pb.resetBaseVelocity(self.body_id, np.asarray(sp.velocity, float).tolist(),
                             omega.tolist(), physicsClientId=self._client)

    def state(self) -> VehicleState:
        """Ground-truth state now, as :meth:`testbed.sim.vehicle.Vehicle.state`."""
        pos, quat = pb.getBasePositionAndOrientation(self.body_id, physicsClientId=self._client)
        lin, ang = pb.getBaseVelocity(self.body_id, physicsClientId=self._client)
        return VehicleState(self.name, self.world.time, np.array(pos), np.array(lin),
                            np.array(quat), np.array(ang))

    def rotor_hub_positions_world(self) -> np.ndarray:
        """(N, 3) rotor hub positions in the world, ENU m."""
        s = self.state()
        return s.position + s.rotation.apply(self.airframe.rotor_positions)

    # -- StepParticipant ----------------------------------------------------------------------
    def pre_step(self, world: World, dt: float) -> None:
        """Nothing to apply: the body is placed after the step."""

    def post_step(self, world: World, dt: float) -> None:
        """Place the body on the path at the world's new time."""
        self._place()
