"""A flying multirotor in the world: airframe + rotor physics + cascaded flight control.

:class:`Vehicle` is a :class:`testbed.sim.world.StepParticipant`. Its constructor loads the
airframe's
URDF into the world's PyBullet client, claims the body under the vehicle's name and **adds itself
to the world** (do not call ``world.add`` again). ``world.remove(name)`` removes it and its body.

Physics per world step (240 Hz by default):

* ``pre_step``: every ``physics_hz / control_hz`` steps the controller reads the ground-truth state
  and the trajectory's setpoint and sets new rotor speed commands. Then each rotor's thrust
  ``kf ω_i²`` is applied along body +z **at its own position** (``applyExternalForce``, link
  frame), the summed reaction yaw torque ``-Σ spin_i km ω_i²`` about body z
  (``applyExternalTorque``, rotated to the world frame by us — see the note below) and the linear
  drag ``-R diag(d) Rᵀ v`` at the centre of mass (world frame).
* ``post_step``: the rotor speeds follow their commands through the first-order motor lag.

PyBullet's default link damping (0.04 linear and angular) is switched off: it would be an
unmodelled drag; the airframe's linear drag is the only one. The URDF is loaded with
``URDF_USE_INERTIA_FROM_FILE`` (otherwise PyBullet recomputes the inertia from the collision
shapes). Torque frames: older PyBullet swapped ``LINK_FRAME`` and ``WORLD_FRAME`` in
``applyExternalTorque`` for the base (github.com/bulletphysics/bullet3/issues/1949, fixed
upstream in pull request 3950); we rotate the torque into the world frame ourselves and
``tests/sim/test_flight_physics.py`` checks the yaw sign on an upright and a tilted body.
Everything is deterministic: no random draws.

The trajectory is sampled at ``world.time - t0``, where ``t0`` is the world time when it was set
(the constructor's ``trajectory`` starts at construction), so a trajectory's own clock starts at 0.
Without a trajectory the vehicle holds its initial position and yaw.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as pb

from testbed.errors import ConfigError
from testbed.sim.airframe import Airframe, ControlGains, load_airframe
from testbed.sim.control import CascadedController
from testbed.sim.rotor import RotorBank
from testbed.sim.setpoints import HoldSetpoint, Trajectory
from testbed.sim.state import VehicleState
from testbed.sim.world import World

__all__ = ["Airframe", "ControlGains", "Vehicle", "load_airframe"]


class Vehicle:
    """One multirotor flying in ``world``.

    Parameters
    ----------
    world:
        The world to join (the vehicle adds itself).
    airframe:
        An :class:`Airframe`, or a name / TOML path passed to :func:`load_airframe`.
    name:
        Unique participant name (also the body's owner name for segmentation look-ups).
    position:
        (3,) initial centre-of-mass position, ENU m.
    yaw:
        Initial heading of the body x axis, rad CCW from east (level attitude).
    trajectory:
        Trajectory to track (:class:`testbed.sim.setpoints.Trajectory`); default: hold the start.
    """

    def __init__(self, world: World, airframe: Airframe | str | Path, name: str,
                 position: np.ndarray | tuple[float, float, float], yaw: float = 0.0,
                 trajectory: Trajectory | None = None):
        if name in world:
            raise ConfigError(f"vehicle: a participant named {name!r} already exists")
        self.world = world
        self.name = name
        self.airframe = airframe if isinstance(airframe, Airframe) else load_airframe(airframe)
        af = self.airframe
        pos = np.asarray(position, dtype=float)
        if pos.shape != (3,) or not np.isfinite(pos).all():
            raise ConfigError(f"vehicle {name!r}: position must be 3 finite numbers: {position}")
        ratio = world.config.physics_hz / af.gains.control_hz
        self._decimation = max(1, round(ratio))
        if abs(ratio - self._decimation) > 1e-6:
            raise ConfigError(f"vehicle {name!r}: control_hz {af.gains.control_hz} must divide the "
                              f"physics rate {world.config.physics_hz}")
        self._client = world.client
        self.body_id = pb.loadURDF(
            str(af.urdf_path), pos.tolist(), pb.getQuaternionFromEuler([0.0, 0.0, float(yaw)]),
            flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=self._client)
        pb.changeDynamics(self.body_id, -1, linearDamping=0.0, angularDamping=0.0,
                          physicsClientId=self._client)
        self.controller = CascadedController(af, gravity=world.config.gravity)
        # start with the rotors at the speeds that hover the vehicle (no drop at t = 0)
        hover = self.controller.mixer.mix(
            np.array([af.mass * world.config.gravity, 0.0, 0.0, 0.0]),
            np.full(af.n_rotors, af.omega_max**2))
        self.rotors = RotorBank(af.rotor_spin, af.kf, af.km, af.motor_tau, af.omega_max)
        self.rotors.omega[:] = np.sqrt(hover)
        self.rotors.command[:] = self.rotors.omega
        self._positions = [tuple(p) for p in af.rotor_positions.tolist()]
        self._drag = np.array(af.drag)
        self._ref: Trajectory = HoldSetpoint(tuple(pos.tolist()), float(yaw))
        self._t0 = world.time
        self._manual: np.ndarray | None = None
        if trajectory is not None:
            self.set_trajectory(trajectory)
        world.claim_body(self.body_id, name)
        world.add(self)

    # -- trajectory ---------------------------------------------------------------------------
    @property
    def trajectory(self) -> Trajectory:
        return self._ref

    def set_trajectory(self, ref: Trajectory, t0: float | None = None) -> None:
        """Track ``ref`` from now on; it is sampled at ``world.time - t0`` (default t0 = now)."""
        if not hasattr(ref, "sample"):
            raise ConfigError(f"vehicle {self.name!r}: trajectory {ref!r} has no sample(t)")
        self._ref = ref
        self._t0 = self.world.time if t0 is None else float(t0)

    # -- state --------------------------------------------------------------------------------
    def _raw_state(self) -> tuple[np.ndarray, tuple, np.ndarray, np.ndarray, np.ndarray]:
        pos, quat = pb.getBasePositionAndOrientation(self.body_id, physicsClientId=self._client)
        lin, ang = pb.getBaseVelocity(self.body_id, physicsClientId=self._client)
        rot = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
        return np.array(pos), quat, np.array(lin), np.array(ang), rot

    def state(self) -> VehicleState:
        """Ground-truth state now (ENU position/velocity, body→ENU quaternion xyzw, ENU ω)."""
        pos, quat, lin, ang, _ = self._raw_state()
        return VehicleState(self.name, self.world.time, pos, lin, np.array(quat), ang)

    # -- rotors -------------------------------------------------------------------------------
    @property
    def rotor_speeds(self) -> np.ndarray:
        """(N,) present rotor speeds, rad/s (a copy)."""
        return self.rotors.omega.copy()

    def rotor_thrusts(self) -> np.ndarray:
        """(N,) present rotor thrusts, N."""
        return self.rotors.thrusts()

    def set_rotor_limit(self, i: int, factor: float) -> None:
        """Limit rotor ``i`` to ``factor`` × its maximum speed (0.7 = 30 % less); 1 restores it.

        The mixer is told the new limit (as an ESC reporting its saturation would) and
        redistributes the wrench over the other rotors.
        """
        self.rotors.set_limit(i, factor)

    def set_rotor_efficiency(self, i: int, factor: float) -> None:
        """Fault injection: rotor ``i`` makes ``factor`` × its nominal thrust ``kf ω²`` from now
        on (0.7 = 30 % less thrust at the same speed; 1 restores it; ``factor`` in (0, 1]).

        Unlike :meth:`set_rotor_limit` the controller and mixer are **not** told: they keep
        allocating with the nominal ``kf``, so the missing thrust and roll/pitch torque appear as
        an unknown disturbance that the velocity-loop integrator has to absorb. The reaction yaw
        torque is unchanged (see :mod:`testbed.sim.rotor`). Raises ``ConfigError`` for a bad index
        or
        factor.
        """
        self.rotors.set_efficiency(i, factor)

    def set_rotor_command(self, omega: np.ndarray | None) -> None:
        """Open loop: hold rotor speed commands ``omega`` (N,) rad/s instead of the controller's
        (still clipped to each rotor's limit and passed through the motor lag); ``None`` hands
        the rotors back to the controller. For physics tests and failure injection."""
        if omega is None:
            self._manual = None
            return
        cmd = np.asarray(omega, dtype=float)
        if cmd.shape != (self.airframe.n_rotors,) or not np.isfinite(cmd).all():
            raise ConfigError(f"vehicle {self.name!r}: rotor command must be "
                              f"{self.airframe.n_rotors} finite speeds, got {omega!r}")
        self._manual = cmd.copy()
        self.rotors.set_command(self._manual)

    def rotor_hub_positions_world(self) -> np.ndarray:
        """(N, 3) rotor hub (propeller disc centre) positions in the world, ENU m."""
        pos, _, _, _, rot = self._raw_state()
        return pos + self.airframe.rotor_positions @ rot.T

    # -- StepParticipant ----------------------------------------------------------------------
    def pre_step(self, world: World, dt: float) -> None:
        """Run the controller (at its rate) and apply rotor thrusts, yaw torque and drag."""
        c = self._client
        pos, quat = pb.getBasePositionAndOrientation(self.body_id, physicsClientId=c)
        lin, ang = pb.getBaseVelocity(self.body_id, physicsClientId=c)
        rot = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
        vel = np.array(lin)
        if self._manual is not None:
            self.rotors.set_command(self._manual)
        elif world.step_count % self._decimation == 0:
            t_ref = world.time - self._t0
            period = dt * self._decimation
            ref = self._ref.sample(t_ref)
            # setpoint jerk by a one-period forward difference of the setpoint acceleration
            jerk = (self._ref.sample(t_ref + period).acceleration - ref.acceleration) / period
            cmd = self.controller.update(
                ref, np.array(pos), vel, rot, rot.T @ np.array(ang), period,
                self.rotors.omega_limit, jerk)
            self.rotors.set_command(cmd)
        thrusts = self.rotors.thrusts().tolist()
        for p, t in zip(self._positions, thrusts, strict=True):
            pb.applyExternalForce(self.body_id, -1, (0.0, 0.0, t), p, pb.LINK_FRAME,
                                  physicsClientId=c)
        drag = -(rot @ (self._drag * (rot.T @ vel)))
        pb.applyExternalForce(self.body_id, -1, drag.tolist(), pos, pb.WORLD_FRAME,
                              physicsClientId=c)
        yaw_torque = rot[:, 2] * self.rotors.yaw_torque()
        pb.applyExternalTorque(self.body_id, -1, yaw_torque.tolist(), pb.WORLD_FRAME,
                               physicsClientId=c)

    def post_step(self, world: World, dt: float) -> None:
        """Advance the motor lag by one physics step."""
        self.rotors.advance(dt)
