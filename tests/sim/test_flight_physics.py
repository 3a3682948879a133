"""Rotor physics in PyBullet against textbook oracles (Euler's equations, exponentials)."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest
from scipy.spatial.transform import Rotation

from testbed.errors import ConfigError
from testbed.sim.vehicle import Vehicle
from testbed.sim.world import World, WorldConfig

FREE = WorldConfig(gravity=0.0, ground_plane=False)  # free space: only our forces act


def _open_loop(world, vehicle, omega, seconds):
    vehicle.set_rotor_command(omega)
    vehicle.rotors.omega[:] = vehicle.rotors.command  # start at the commanded speeds (no lag)
    world.step(round(seconds * world.config.physics_hz))


@pytest.mark.parametrize("tilt", [0.0, math.pi / 2])
def test_ccw_rotors_faster_yaw_the_body_clockwise_at_the_euler_rate(tilt):
    """Spin +1 (CCW from above) rotors faster → reaction torque −km Σ spin ω² < 0 → the body
    turns clockwise about its own z axis. Oracle: ω_z(t) = τ t / Izz (Euler, no other torque:
    the thrust moments cancel because the CCW and CW rotor sets are each symmetric)."""
    with World(FREE) as w:
        v = Vehicle(w, "m300", "m300", (0.0, 0.0, 0.0))
        # tilt the body 90° about world x (body z → world −y): the torque must follow the body
        q = Rotation.from_euler("x", tilt).as_quat()
        pb.resetBasePositionAndOrientation(v.body_id, (0, 0, 0), q, physicsClientId=w.client)
        af = v.airframe
        omega = np.where(af.rotor_spin > 0, 0.6, 0.5) * af.omega_max
        tau = -af.km * np.dot(af.rotor_spin, omega**2)
        assert tau < 0
        t = 0.5
        _open_loop(w, v, omega, t)
        s = v.state()
        body_rate = s.rotation.inv().apply(s.angular_velocity)
        expected = tau * t / af.inertia[2, 2]
        assert body_rate[2] == pytest.approx(expected, rel=1e-3)
        assert np.allclose(body_rate[:2], 0.0, atol=1e-3 * abs(expected))
        # the world-frame yaw rate is along the tilted body z axis
        assert np.allclose(s.angular_velocity, s.rotation.apply([0, 0, expected]), atol=1e-3)


def test_left_rotors_faster_roll_right_side_down_by_r_cross_f():
    """Rotors with y > 0 at higher thrust: torque τx = Σ y kf ω² > 0 (right-hand rule about +x
    rolls the left side up). Oracle: ω_x(t) = τx t / Ixx. Yaw torques cancel (one CCW, one CW
    on each side)."""
    with World(FREE) as w:
        v = Vehicle(w, "m300", "m300", (0.0, 0.0, 0.0))
        af = v.airframe
        left = af.rotor_positions[:, 1] > 0
        omega = np.where(left, 0.56, 0.5) * af.omega_max
        tx = float(np.sum(af.rotor_positions[:, 1] * af.kf * omega**2))
        t = 0.2
        _open_loop(w, v, omega, t)
        s = v.state()
        body_rate = s.rotation.inv().apply(s.angular_velocity)
        assert tx > 0
        assert body_rate[0] == pytest.approx(tx * t / af.inertia[0, 0], rel=2e-3)


def test_linear_drag_decays_velocity_exponentially_and_no_hidden_damping():
    """Rotors stopped, initial velocity along body x: m dv/dt = −d_x v → v = v0 exp(−d_x t / m).
    PyBullet's default 0.04 link damping would make the decay ~55 % faster; it is off."""
    with World(FREE) as w:
        v = Vehicle(w, "zf_f1200", "zf", (0.0, 0.0, 0.0))
        af = v.airframe
        pb.resetBaseVelocity(v.body_id, [5.0, 0.0, 0.0], [0, 0, 0], physicsClientId=w.client)
        t = 2.0
        _open_loop(w, v, np.zeros(af.n_rotors), t)
        expected = 5.0 * math.exp(-af.drag[0] * t / af.mass)
        assert v.state().velocity[0] == pytest.approx(expected, rel=2e-3)


def test_motor_lag_is_first_order_and_saturates_at_the_rotor_limit():
    with World(FREE) as w:
        v = Vehicle(w, "m300", "m300", (0.0, 0.0, 0.0))
        af = v.airframe
        v.rotors.omega[:] = 0.0
        v.set_rotor_limit(1, 0.7)
        v.set_rotor_command(np.full(af.n_rotors, 2.0 * af.omega_max))  # beyond every limit
        n = 24  # 0.1 s
        w.step(n)
        t = n * w.dt
        limit = af.omega_max * np.array([1.0, 0.7, 1.0, 1.0])
        # oracle: ω(t) = ω_cmd (1 − exp(−t/τ)) with the command clipped at the limit
        assert np.allclose(v.rotor_speeds, limit * (1 - math.exp(-t / af.motor_tau)), rtol=1e-9)
        w.step(240)
        assert np.allclose(v.rotor_speeds, limit, rtol=1e-6)
        assert np.allclose(v.rotor_thrusts(), af.kf * v.rotor_speeds**2)
        with pytest.raises(ConfigError, match="factor"):
            v.set_rotor_limit(0, 1.5)
        with pytest.raises(ConfigError, match="index"):
            v.set_rotor_limit(4, 0.5)


def test_rotor_hubs_follow_the_body_pose():
    with World(FREE) as w:
        v = Vehicle(w, "zf_f1200", "zf", (1.0, 2.0, 3.0))
        rot = Rotation.from_euler("zyx", [0.7, 0.2, -0.3])
        pb.resetBasePositionAndOrientation(v.body_id, (4, 5, 6), rot.as_quat(),
                                           physicsClientId=w.client)
        expected = np.array([4.0, 5.0, 6.0]) + rot.apply(v.airframe.rotor_positions)
        assert np.allclose(v.rotor_hub_positions_world(), expected, atol=1e-9)


def test_same_inputs_give_bit_identical_flights():
    def fly():
        with World() as w:
            a = Vehicle(w, "m300", "a", (0.0, 0.0, 10.0))
            Vehicle(w, "zf_f1200", "b", (-8.0, 0.0, 5.0))
            a.set_rotor_limit(2, 0.8)
            w.step(480)
            return np.concatenate([w["a"].state().position, w["b"].state().quaternion,
                                   a.rotor_speeds])

    assert np.array_equal(fly(), fly())


def test_remove_vehicle_removes_its_body_and_duplicate_names_are_refused():
    with World() as w:
        v = Vehicle(w, "m300", "m300", (0.0, 0.0, 10.0))
        with pytest.raises(ConfigError, match="already exists"):
            Vehicle(w, "zf_f1200", "m300", (5.0, 0.0, 10.0))
        n = pb.getNumBodies(physicsClientId=w.client)
        w.remove("m300")
        assert "m300" not in w and w.owner_of(v.body_id) is None
        assert pb.getNumBodies(physicsClientId=w.client) == n - 1
        w.step(10)
