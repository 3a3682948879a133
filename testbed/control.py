"""Cascaded multirotor flight control: position → velocity → attitude → body rates → rotor speeds.

Design (thrust-vector / geometric attitude control after Lee, Leok & McClamroch 2010, with the
PX4-style P/PI cascade on top):

1. Position (P): ``v_cmd = v_ref + Kp ⊙ (p_ref - p)``; the correction term is clamped to
   ``max_speed_xy`` (horizontal norm) and ``max_speed_z``.
2. Velocity (PI): ``a_cmd = a_ref + Kv ⊙ (v_cmd - v) + Ki ⊙ ∫(v_cmd - v) dt``; each integral term is
   clamped to ``vel_i_limit`` (m/s², anti-windup). The integral removes steady errors such as a
   mass or drag mismatch, so hover converges to the set point exactly.
3. Thrust vector: ``f = m (a_cmd + g e_z) + D_w v`` (the linear drag, known from the airframe, is
   fed forward). Its tilt from vertical is limited to ``max_tilt`` by shortening the horizontal
   part. The desired body z axis is ``b3 = f / |f|``; the desired attitude ``R_d`` has that z axis
   and the body x axis as close to the reference yaw as it allows. The collective thrust is the
   projection on the current body z axis, ``T = f · R e_z`` (less thrust while still tilting).
4. Attitude (P on SO(3)): ``e_R = ½ vee(R_dᵀ R - Rᵀ R_d)``,
   ``ω_cmd = -K_att ⊙ e_R + Rᵀ R_d ω_d`` (body rad/s), clamped to ``max_rate``. This geometric
   error is well defined for any attitude error. ``ω_d`` is the feed-forward rate at which the
   desired thrust direction turns, from the reference jerk (differential flatness, Mellinger &
   Kumar 2011); :class:`testbed.vehicle.Vehicle` supplies the jerk as a one-period forward
   difference of the reference acceleration. Without it the tilt lags the reference
   acceleration by the attitude loop's ~0.4 s and a 2.5 m/s manoeuvre leaves ~0.4 m of error.
5. Rate (P + rigid-body feed-forward): ``τ = J (K_rate ⊙ (ω_cmd - ω)) + ω × J ω`` (body N·m).
6. Mixer (:mod:`testbed.mixer`): ``[T, τ]`` → squared rotor speeds with saturation priorities,
   then ``omega_cmd = sqrt(u)``.

The whole cascade runs at ``gains.control_hz`` (240 Hz by default: every physics step) with a
zero-order hold in between; the motor lag and physics run at the world rate. The controller is
pure (no PyBullet): it takes arrays, so it can be tested and reused on its own.
"""

from __future__ import annotations

import math

import numpy as np

from testbed.airframe import Airframe
from testbed.mixer import Mixer, allocation_matrix
from testbed.reference import ReferencePoint

GRAVITY = 9.80665  # m/s², the world's standard gravity (testbed.world.WorldConfig default)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for (3,) vectors (np.cross costs ~30 µs of Python overhead per call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _vee_skew_error(rd: np.ndarray, r: np.ndarray) -> np.ndarray:
    """½ vee(R_dᵀ R − Rᵀ R_d) (3,) for rotation matrices (3, 3)."""
    m = rd.T @ r
    return 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])


class CascadedController:
    """Position-tracking controller of one multirotor; gains and geometry from the airframe.

    Call :meth:`update` once per control period with the measured state; it returns the rotor
    speed command (N,) rad/s. ``gravity`` (m/s²) must match the world's.
    """

    def __init__(self, airframe: Airframe, gravity: float = GRAVITY):
        self.af = airframe
        g = airframe.gains
        self.g = float(gravity)
        self.mass = airframe.mass
        self.J = np.array(airframe.inertia, dtype=float)
        self.kp = np.array(g.pos_p)
        self.kv = np.array(g.vel_p)
        self.ki = np.array(g.vel_i)
        self.ki_lim = g.vel_i_limit
        self.katt = np.array(g.att_p)
        self.krate = np.array(g.rate_p)
        self.max_rate = np.array(g.max_rate)
        self.tan_tilt = math.tan(g.max_tilt)
        self.max_xy, self.max_z = g.max_speed_xy, g.max_speed_z
        self.drag = np.array(airframe.drag)
        self.allocation = allocation_matrix(airframe.rotor_positions, airframe.rotor_spin,
                                            airframe.kf, airframe.km)
        self.mixer = Mixer(self.allocation)
        self.integral = np.zeros(3)  # ∫(v_cmd − v) dt weighted by Ki: m/s²
        self.last_wrench = np.zeros(4)  # requested [T, τx, τy, τz]
        self.last_rate_cmd = np.zeros(3)

    def reset(self) -> None:
        """Forget the integrator state (e.g. when a new reference starts far away)."""
        self.integral[:] = 0.0

    def update(self, ref: ReferencePoint, position: np.ndarray, velocity: np.ndarray,
               rotation: np.ndarray, omega_body: np.ndarray, dt: float,
               omega_limit: np.ndarray, jerk: np.ndarray | None = None) -> np.ndarray:
        """One control step.

        ``position``, ``velocity`` (3,) ENU m, m/s; ``rotation`` (3, 3) body→world;
        ``omega_body`` (3,) body FLU rad/s; ``dt`` control period s; ``omega_limit`` (N,) rad/s
        each rotor's present maximum speed; ``jerk`` (3,) m/s³ the reference jerk for the body
        rate feed-forward (None: no feed-forward). Returns the rotor speed command (N,) rad/s.
        """
        # 1. position loop
        corr = self.kp * (ref.position - position)
        h = math.hypot(corr[0], corr[1])
        if h > self.max_xy:
            corr[:2] *= self.max_xy / h
        corr[2] = min(max(corr[2], -self.max_z), self.max_z)
        ev = ref.velocity + corr - velocity
        # 2. velocity loop
        self.integral = np.clip(self.integral + self.ki * ev * dt, -self.ki_lim, self.ki_lim)
        acc = ref.acceleration + self.kv * ev + self.integral
        # 3. thrust vector with drag feed-forward (drag along body axes, rotated to world)
        v_body = rotation.T @ velocity
        f = self.mass * acc + rotation @ (self.drag * v_body)
        f[2] += self.mass * self.g
        fz = max(f[2], 0.1 * self.mass * self.g)
        f[2] = fz
        h = math.hypot(f[0], f[1])
        if h > fz * self.tan_tilt:
            f[:2] *= fz * self.tan_tilt / h
        b3 = f / math.sqrt(f @ f)
        c1 = np.array([math.cos(ref.yaw), math.sin(ref.yaw), 0.0])
        b2 = _cross(b3, c1)
        n2 = math.sqrt(b2 @ b2)
        if n2 < 1e-6:  # thrust along the yaw direction (|tilt| = 90°): keep the current heading
            b2 = _cross(b3, rotation[:, 0])
            n2 = math.sqrt(b2 @ b2)
        b2 /= n2
        rd = np.column_stack((_cross(b2, b3), b2, b3))
        thrust = max(float(f @ rotation[:, 2]), 0.0)
        # 4. attitude loop, plus the body-rate feed-forward that turns the thrust vector as fast
        # as the reference acceleration turns: ḃ3 = (ḟ − (b3·ḟ) b3) / |f| with ḟ = m j, and
        # ḃ3 = ω × b3 gives ω_d = (−b2·ḃ3, b1·ḃ3, 0) in the desired frame, applied as Rᵀ R_d ω_d.
        rate_cmd = -self.katt * _vee_skew_error(rd, rotation)
        if jerk is not None:
            fdot = self.mass * jerk
            b3dot = (fdot - (b3 @ fdot) * b3) / math.sqrt(f @ f)
            ff_world = rd[:, 0] * -(rd[:, 1] @ b3dot) + rd[:, 1] * (rd[:, 0] @ b3dot)
            rate_cmd += rotation.T @ ff_world
        rate_cmd = np.clip(rate_cmd, -self.max_rate, self.max_rate)
        # 5. rate loop
        jw = self.J @ omega_body
        torque = self.J @ (self.krate * (rate_cmd - omega_body)) + _cross(omega_body, jw)
        # 6. mixer
        wrench = np.array([thrust, torque[0], torque[1], torque[2]])
        self.last_wrench = wrench
        self.last_rate_cmd = rate_cmd
        u = self.mixer.mix(wrench, omega_limit**2)
        return np.sqrt(u)
