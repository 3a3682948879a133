"""Cascaded multirotor flight control: position → velocity → attitude → body rates → rotor speeds.

Thrust-vector / geometric attitude control (Lee, Leok & McClamroch 2010) under a PX4-style P/PI
cascade, one named method per stage:

1. Position (P): ``v_cmd = v_ref + Kp ⊙ (p_ref - p)``; the correction is clamped to
   ``max_speed_xy`` (horizontal norm) and ``max_speed_z``.
2. Velocity (PI): ``a_cmd = a_ref + Kv ⊙ (v_cmd - v) + Ki ⊙ ∫(v_cmd - v) dt``, each integral term
   clamped to ``vel_i_limit`` (anti-windup). Weight and drag are fed forward, so the small
   integral only trims steady errors such as a mass or drag mismatch.
3. Thrust vector: ``f = m (a_cmd + g e_z) + D_w v`` (the airframe's linear drag fed forward), its
   tilt limited to ``max_tilt``. The desired attitude ``R_d`` has body z ``b3 = f / |f|`` and its
   x axis as close to the setpoint yaw as allowed; the collective thrust is ``T = f · R e_z``.
4. Attitude (P on SO(3)): ``e_R = ½ vee(R_dᵀ R - Rᵀ R_d)``, ``ω_cmd = -K_att ⊙ e_R + Rᵀ R_d ω_d``
   clamped to ``max_rate``. ``ω_d`` is the rate at which the desired thrust direction turns,
   from the setpoint jerk (differential flatness, Mellinger & Kumar 2011); without it the tilt
   lags the setpoint acceleration by the attitude loop's delay.
5. Rate (P + rigid-body feed-forward): ``τ = J (K_rate ⊙ (ω_cmd - ω)) + ω × J ω`` (body N·m).
6. Mixer (:mod:`testbed.sim.mixer`): ``[T, τ]`` → squared rotor speeds with saturation
   priorities, then ``omega_cmd = sqrt(u)``.

The cascade runs at ``gains.control_hz`` with a zero-order hold in between. The controller is
pure (no PyBullet). Stages 1-5 are written in scalar Python floats, which for 3-vectors is
faster than numpy's per-call overhead; ``tests/sim/test_flight_control.py`` checks them against
a numpy transcription of the equations. The inertia is diagonal (principal axes).
"""

from __future__ import annotations

import math

import numpy as np

from testbed.sim.airframe import Airframe
from testbed.sim.mixer import Mixer, allocation_matrix
from testbed.sim.setpoints import Setpoint

GRAVITY = 9.80665  # m/s², the world's standard gravity (testbed.sim.world.WorldConfig default)

Vec3 = tuple[float, float, float]
Rot9 = tuple[float, float, float, float, float, float, float, float, float]  # row-major


class CascadedController:
    """Position-tracking controller of one multirotor; gains and geometry from the airframe.

    Call :meth:`update` once per control period with the measured state; it returns the rotor
    speed command (N,) rad/s. ``gravity`` (m/s²) must match the world's. After each call
    ``last_wrench`` (4,) holds the requested [T (N), τx, τy, τz (N·m, body)] and
    ``last_rate_cmd`` (3,) the body-rate command (rad/s).
    """

    def __init__(self, airframe: Airframe, gravity: float = GRAVITY):
        self.af = airframe
        g = airframe.gains
        self.g = float(gravity)
        self.mass = float(airframe.mass)
        self.J = tuple(float(v) for v in np.diag(airframe.inertia))
        self.kp = tuple(g.pos_p)
        self.kv = tuple(g.vel_p)
        self.ki = tuple(g.vel_i)
        self.ki_lim = float(g.vel_i_limit)
        self.katt = tuple(g.att_p)
        self.krate = tuple(g.rate_p)
        self.max_rate = tuple(g.max_rate)
        self.tan_tilt = math.tan(g.max_tilt)
        self.max_xy, self.max_z = float(g.max_speed_xy), float(g.max_speed_z)
        self.drag = tuple(float(v) for v in airframe.drag)
        self.allocation = allocation_matrix(airframe.rotor_positions, airframe.rotor_spin,
                                            airframe.kf, airframe.km)
        self.mixer = Mixer(self.allocation)
        self.integral = [0.0, 0.0, 0.0]  # Ki ∫(v_cmd − v) dt per world axis, m/s²
        self.last_wrench = np.zeros(4)
        self.last_rate_cmd = np.zeros(3)

    def reset(self) -> None:
        """Forget the integrator state (e.g. when a new trajectory starts far away)."""
        self.integral = [0.0, 0.0, 0.0]

    def update(self, ref: Setpoint, position: np.ndarray, velocity: np.ndarray,
               rotation: np.ndarray, omega_body: np.ndarray, dt: float,
               omega_limit: np.ndarray, jerk: np.ndarray | None = None) -> np.ndarray:
        """One control step.

        ``position``, ``velocity`` (3,) ENU m, m/s; ``rotation`` (3, 3) body→world;
        ``omega_body`` (3,) body FLU rad/s; ``dt`` control period s; ``omega_limit`` (N,) rad/s
        each rotor's present maximum speed; ``jerk`` (3,) m/s³ the setpoint jerk for the body
        rate feed-forward (None: no feed-forward). Returns the rotor speed command (N,) rad/s.
        """
        p = tuple(np.asarray(position, dtype=float).tolist())
        v = tuple(np.asarray(velocity, dtype=float).tolist())
        rot = tuple(np.asarray(rotation, dtype=float).ravel().tolist())
        w = tuple(np.asarray(omega_body, dtype=float).tolist())
        err = self._velocity_error(ref, p, v)
        acc = self._acceleration_command(ref, err, dt)
        f = self._thrust_vector(acc, v, rot)
        b1, b2, b3, fn = self._desired_axes(f, ref.yaw, rot)
        thrust = max(f[0] * rot[2] + f[1] * rot[5] + f[2] * rot[8], 0.0)
        rate = self._rate_command(b1, b2, b3, rot)
        if jerk is not None:
            rate = self._add_rate_feed_forward(rate, jerk, fn, b1, b2, b3, rot)
        rate = self._clamp_rate(rate)
        torque = self._torque(rate, w)
        return self._mix(thrust, torque, rate, omega_limit)

    def _velocity_error(self, ref: Setpoint, p: Vec3, v: Vec3) -> Vec3:
        """Stage 1, position loop: ``v_cmd − v`` with ``v_cmd`` the feed-forward plus the
        clamped P correction."""
        px, py, pz = p
        vx, vy, vz = v
        qx, qy, qz = np.asarray(ref.position, dtype=float).tolist()
        ux, uy, uz = np.asarray(ref.velocity, dtype=float).tolist()
        kp = self.kp
        cx, cy, cz = kp[0] * (qx - px), kp[1] * (qy - py), kp[2] * (qz - pz)
        h = math.hypot(cx, cy)
        if h > self.max_xy:
            cx, cy = cx * self.max_xy / h, cy * self.max_xy / h
        cz = min(max(cz, -self.max_z), self.max_z)
        return ux + cx - vx, uy + cy - vy, uz + cz - vz

    def _acceleration_command(self, ref: Setpoint, err: Vec3, dt: float) -> Vec3:
        """Stage 2, velocity loop (PI, clamped integral): the commanded acceleration."""
        ex, ey, ez = err
        ax, ay, az = np.asarray(ref.acceleration, dtype=float).tolist()
        kv, ki, lim = self.kv, self.ki, self.ki_lim
        it = self.integral
        it[0] = min(max(it[0] + ki[0] * ex * dt, -lim), lim)
        it[1] = min(max(it[1] + ki[1] * ey * dt, -lim), lim)
        it[2] = min(max(it[2] + ki[2] * ez * dt, -lim), lim)
        ax += kv[0] * ex + it[0]
        ay += kv[1] * ey + it[1]
        az += kv[2] * ez + it[2]
        return ax, ay, az

    def _thrust_vector(self, acc: Vec3, v: Vec3, rot: Rot9) -> Vec3:
        """Stage 3a: ``f = m (a + g e_z) + R diag(d) Rᵀ v``, tilt-limited to ``max_tilt``."""
        ax, ay, az = acc
        vx, vy, vz = v
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
        m = self.mass
        dx, dy, dz = self.drag
        bx = dx * (r00 * vx + r10 * vy + r20 * vz)
        by = dy * (r01 * vx + r11 * vy + r21 * vz)
        bz = dz * (r02 * vx + r12 * vy + r22 * vz)
        fx = m * ax + r00 * bx + r01 * by + r02 * bz
        fy = m * ay + r10 * bx + r11 * by + r12 * bz
        fz = max(m * (az + self.g) + r20 * bx + r21 * by + r22 * bz, 0.1 * m * self.g)
        h = math.hypot(fx, fy)
        if h > fz * self.tan_tilt:
            fx, fy = fx * fz * self.tan_tilt / h, fy * fz * self.tan_tilt / h
        return fx, fy, fz

    @staticmethod
    def _desired_axes(f: Vec3, yaw: float, rot: Rot9) -> tuple[Vec3, Vec3, Vec3, float]:
        """Stage 3b: the desired body axes b1, b2, b3 (b3 along ``f``, b1 towards ``yaw``) and
        ``|f|``."""
        fx, fy, fz = f
        r00, _, _, r10, _, _, r20, _, _ = rot
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        z0, z1, z2 = fx / fn, fy / fn, fz / fn  # desired body z (b3)
        c0, c1 = math.cos(yaw), math.sin(yaw)
        y0, y1, y2 = -z2 * c1, z2 * c0, z0 * c1 - z1 * c0  # b3 × (cos ψ, sin ψ, 0)
        n = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        if n < 1e-6:  # thrust along the yaw direction (tilt 90°): keep the present heading
            y0, y1, y2 = z1 * r20 - z2 * r10, z2 * r00 - z0 * r20, z0 * r10 - z1 * r00
            n = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        y0, y1, y2 = y0 / n, y1 / n, y2 / n  # b2
        x0, x1, x2 = y1 * z2 - y2 * z1, y2 * z0 - y0 * z2, y0 * z1 - y1 * z0  # b1 = b2 × b3
        return (x0, x1, x2), (y0, y1, y2), (z0, z1, z2), fn

    def _rate_command(self, b1: Vec3, b2: Vec3, b3: Vec3, rot: Rot9) -> Vec3:
        """Stage 4, attitude loop: ``-K_att ⊙ e_R`` with ``e_R = ½ vee(R_dᵀ R − Rᵀ R_d)``;
        ``(R_dᵀ R)_ij = b_i · (column j of R)``."""
        x0, x1, x2 = b1
        y0, y1, y2 = b2
        z0, z1, z2 = b3
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
        m21 = z0 * r01 + z1 * r11 + z2 * r21
        m12 = y0 * r02 + y1 * r12 + y2 * r22
        m02 = x0 * r02 + x1 * r12 + x2 * r22
        m20 = z0 * r00 + z1 * r10 + z2 * r20
        m10 = y0 * r00 + y1 * r10 + y2 * r20
        m01 = x0 * r01 + x1 * r11 + x2 * r21
        ka = self.katt
        sx = -ka[0] * 0.5 * (m21 - m12)
        sy = -ka[1] * 0.5 * (m02 - m20)
        sz = -ka[2] * 0.5 * (m10 - m01)
        return sx, sy, sz

    def _add_rate_feed_forward(self, rate: Vec3, jerk: np.ndarray, fn: float, b1: Vec3,
                               b2: Vec3, b3: Vec3, rot: Rot9) -> Vec3:
        """Stage 4 feed-forward: ``rate + Rᵀ R_d ω_d``, where ``ḃ3 = (ḟ − (b3·ḟ) b3) / |f|`` with
        ``ḟ = m j`` and ``ω_d = (−b2·ḃ3, b1·ḃ3, 0)``."""
        sx, sy, sz = rate
        x0, x1, x2 = b1
        y0, y1, y2 = b2
        z0, z1, z2 = b3
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
        m = self.mass
        jx, jy, jz = np.asarray(jerk, dtype=float).tolist()
        jx, jy, jz = m * jx / fn, m * jy / fn, m * jz / fn
        dot = z0 * jx + z1 * jy + z2 * jz
        d0, d1, d2 = jx - dot * z0, jy - dot * z1, jz - dot * z2
        w1 = -(y0 * d0 + y1 * d1 + y2 * d2)
        w2 = x0 * d0 + x1 * d1 + x2 * d2
        g0, g1, g2 = x0 * w1 + y0 * w2, x1 * w1 + y1 * w2, x2 * w1 + y2 * w2  # R_d ω_d
        sx += r00 * g0 + r10 * g1 + r20 * g2  # Rᵀ (R_d ω_d)
        sy += r01 * g0 + r11 * g1 + r21 * g2
        sz += r02 * g0 + r12 * g1 + r22 * g2
        return sx, sy, sz

    def _clamp_rate(self, rate: Vec3) -> Vec3:
        sx, sy, sz = rate
        mr = self.max_rate
        return (min(max(sx, -mr[0]), mr[0]), min(max(sy, -mr[1]), mr[1]),
                min(max(sz, -mr[2]), mr[2]))

    def _torque(self, rate: Vec3, w: Vec3) -> Vec3:
        """Stage 5, rate loop: ``τ = J K_rate (ω_cmd − ω) + ω × J ω``."""
        sx, sy, sz = rate
        wx, wy, wz = w
        jx, jy, jz = self.J
        kr = self.krate
        tx = jx * kr[0] * (sx - wx) + (jz - jy) * wy * wz
        ty = jy * kr[1] * (sy - wy) + (jx - jz) * wz * wx
        tz = jz * kr[2] * (sz - wz) + (jy - jx) * wx * wy
        return tx, ty, tz

    def _mix(self, thrust: float, torque: Vec3, rate: Vec3,
             omega_limit: np.ndarray) -> np.ndarray:
        """Stage 6, mixer: the wrench to rotor speeds; records ``last_wrench``/``last_rate_cmd``."""
        wrench = np.array([thrust, *torque])
        self.last_wrench = wrench
        self.last_rate_cmd = np.array(rate)
        return np.sqrt(self.mixer.mix(wrench, np.asarray(omega_limit) ** 2))
