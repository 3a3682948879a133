"""Closed-loop flight: hover, step responses, a smooth paper-like manoeuvre, a weakened rotor.

Every airframe flies with the same code; the octocopter test file proves that a rotor count the
code was never written for flies with no change. Tolerances are derived in each test.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from testbed.sim.setpoints import HoldSetpoint, Setpoint
from testbed.sim.vehicle import Vehicle
from testbed.sim.world import World

FRAMES = ("m300", "zf_f1200", "octo_test", "mini_quad")
G = 9.80665


@dataclasses.dataclass(frozen=True)
class SmoothClimb:
    """Hover at ``start`` for ``t_hold`` s, then reach velocity ``v_end`` (m/s, ENU) along a
    minimum-jerk ramp of ``t_ramp`` s and keep it: the paper's "move forward at 2-2.5 m/s and
    climb at 2-2.5 m/s for 10 s" with a smooth start. Speed profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵."""

    start: tuple[float, float, float]
    v_end: tuple[float, float, float]
    t_hold: float = 1.0
    t_ramp: float = 2.0
    duration: float = 13.0
    yaw: float = 0.0

    def sample(self, t: float) -> Setpoint:
        p0, ve, T = np.array(self.start), np.array(self.v_end), self.t_ramp
        tau = min(max((t - self.t_hold) / T, 0.0), 1.0)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T
        integral = 2.5 * tau**4 - 3 * tau**5 + tau**6  # ∫₀^τ s, so position = T·∫ + cruise
        cruise = max(min(t, self.duration) - self.t_hold - T, 0.0)
        if t > self.duration:
            return Setpoint(p0 + ve * (T * 0.5 + cruise), np.zeros(3), np.zeros(3), self.yaw)
        return Setpoint(p0 + ve * (T * integral + cruise), ve * s, ve * ds, self.yaw)


def _fly(world, vehicles, seconds):
    """Step the world; return (times, {name: (positions (T,3), tilt (T,) rad)})."""
    n = round(seconds * world.config.physics_hz)
    pos = {v.name: np.empty((n, 3)) for v in vehicles}
    tilt = {v.name: np.empty(n) for v in vehicles}
    times = np.empty(n)
    for k in range(n):
        world.step()
        times[k] = world.time
        for v in vehicles:
            s = v.state()
            pos[v.name][k] = s.position
            qx, qy = s.quaternion[0], s.quaternion[1]
            tilt[v.name][k] = math.acos(min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy)))  # R_zz
    return times, pos, tilt


@pytest.mark.parametrize("name", FRAMES)
def test_hover_holds_10_m_within_5_cm_with_thrust_equal_to_weight(name):
    """Start at the 10 m hover point with the rotors at hover speed, kicked: 0.5-0.7 m/s and
    0.2-0.3 rad/s about every axis (a gust). Settle time 3 s, then hold 10 s: within the 5 cm
    floor (measured ≤ 3.3 cm at 3 s, decaying). Thrust along body z balances m·g when level and
    at rest; the 1 % band covers the residual tilt and the integrator's slow trim."""
    import pybullet as pb

    with World() as w:
        v = Vehicle(w, name, name, (3.0, -2.0, 10.0), trajectory=HoldSetpoint((3.0, -2.0, 10.0)))
        pb.resetBaseVelocity(v.body_id, [0.5, -0.5, 0.3], [0.3, -0.3, 0.2],
                             physicsClientId=w.client)
        w.step(3 * 240)  # settle time: 3 s
        thrust = []
        err = []
        for _ in range(10 * 240):
            w.step()
            err.append(np.linalg.norm(v.state().position - [3.0, -2.0, 10.0]))
            thrust.append(v.rotor_thrusts().sum())
        assert max(err) < 0.05 and err[-1] < 0.02
        assert np.allclose(thrust, v.airframe.mass * G, rtol=0.01)
        # every rotor carries thrust, none saturates: hover at 50-61 % of the max speed
        assert (v.rotor_speeds < v.airframe.omega_max).all() and (v.rotor_speeds > 0).all()


def _step_error(name, axis):
    with World() as w:
        start = np.array([0.0, 0.0, 10.0])
        goal = start.copy()
        goal[axis] += 1.0
        v = Vehicle(w, name, name, start, trajectory=HoldSetpoint(tuple(goal)))
        _, pos, tilt = _fly(w, [v], 12.0)
        return pos[name][:, axis] - goal[axis], tilt[name]


@pytest.mark.parametrize("name", ["m300", "zf_f1200"])
@pytest.mark.parametrize("axis", [0, 2])
def test_one_metre_step_settles_without_sustained_oscillation(name, axis):
    """How "no sustained oscillation" is judged on the error e(t) of a 1 m step over 12 s:
    (1) overshoot ≤ 10 % of the step; (2) e changes sign at most twice (a damped second-order
    loop crosses once or twice; a sustained oscillation keeps crossing every half period);
    (3) the error envelope decays: the peak |e| over each later 2 s window (from 4 s on) is no
    larger than the one before (+1 mm for the integrator's slow creep); (4) |e| < 1 cm over the
    last 2 s. The loop design (outer loops ~3× slower than inner ones) makes it near critically
    damped."""
    e, tilt = _step_error(name, axis)
    assert e[0] < -0.9  # it started 1 m short
    assert e.max() <= 0.10
    signs = np.sign(e[np.abs(e) > 1e-4])
    assert np.count_nonzero(np.diff(signs)) <= 2
    windows = [np.abs(e[k * 240:(k + 2) * 240]).max() for k in range(4, 12, 2)]
    assert all(b <= a + 1e-3 for a, b in itertools.pairwise(windows))
    assert np.abs(e[-2 * 240:]).max() < 0.01
    assert tilt.max() < math.radians(35.0)  # max_tilt_deg of the airframes


@pytest.mark.parametrize("name", FRAMES)
def test_smooth_paper_like_manoeuvre_is_tracked_within_0_3_m_rms(name):
    """Forward 2.5 m/s and climb 2.5 m/s for 10 s after a 2 s minimum-jerk ramp (peak 2.3 m/s²).
    With velocity/acceleration/jerk feed-forward the residual error is the lag of the rate loop
    and motor (~0.2 s) on the reference's changing acceleration; the floor is 0.3 m RMS. No crash
    (altitude never below the start) and no flip (tilt well under 35°)."""
    ref = SmoothClimb((0.0, 0.0, 10.0), (2.5, 0.0, 2.5))
    with World() as w:
        v = Vehicle(w, name, name, ref.start, trajectory=ref)
        times, pos, tilt = _fly(w, [v], ref.duration)
        want = np.array([ref.sample(t).position for t in times])
        err = np.linalg.norm(pos[name] - want, axis=1)
        assert math.sqrt(np.mean(err**2)) < 0.3
        assert pos[name][:, 2].min() > 9.9 and tilt[name].max() < math.radians(30.0)
        assert pos[name][-1, 0] == pytest.approx(want[-1, 0], abs=0.1)


def test_yaw_step_turns_the_right_way_and_settles():
    """A 90° yaw step: yaw authority is small (reaction torque only), the yaw rate is clamped at
    60°/s, so the turn takes ≥ 1.5 s; it must settle within 2° by 8 s with ≤ 5 % overshoot and
    keep the position within 5 cm."""
    with World() as w:
        v = Vehicle(w, "zf_f1200", "zf", (0.0, 0.0, 10.0))
        v.set_trajectory(HoldSetpoint((0.0, 0.0, 10.0), yaw=math.pi / 2))
        yaw = []
        for _ in range(8 * 240):
            w.step()
            yaw.append(v.state().yaw)
        yaw = np.array(yaw)
        assert np.all(np.diff(yaw[:240]) >= -1e-6)  # counter-clockwise, the short way
        assert yaw.max() <= math.pi / 2 * 1.05
        assert abs(yaw[-1] - math.pi / 2) < math.radians(2.0)
        assert np.linalg.norm(v.state().position - [0.0, 0.0, 10.0]) < 0.05


def _fly_probing(world, vehicle, seconds, probe):
    """Like :func:`_fly` for one vehicle, also collecting ``probe(vehicle)`` after every step."""
    n = round(seconds * world.config.physics_hz)
    times, pos, tilt, probed = np.empty(n), np.empty((n, 3)), np.empty(n), []
    for k in range(n):
        world.step()
        s = vehicle.state()
        times[k], pos[k] = world.time, s.position
        qx, qy = s.quaternion[0], s.quaternion[1]
        tilt[k] = math.acos(min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy)))
        probed.append(probe(vehicle))
    return times, pos, tilt, np.array(probed)


# The brisk climb: the SmoothClimb manoeuvre with a 1 s ramp, peak reference acceleration
# 1.875 · 2.5 / 1 = 4.69 m/s² forward and up. Sharing thrust equally, each rotor then needs
# ω/ω_max = 0.60 · √(|a + g e_z| / g) = 0.60 · √(15.24 / 9.81) = 0.75 (hover is 0.60), so a
# rotor limited to 0.7 · ω_max must saturate while the ramp's thrust peak lasts.
BRISK = SmoothClimb((0.0, 0.0, 10.0), (2.5, 0.0, 2.5), t_ramp=1.0)


@pytest.mark.slow
@pytest.mark.parametrize("factor", [0.7, 0.5])
def test_hexacopter_holds_altitude_and_tracks_with_a_speed_limited_rotor(factor):
    """Rotor 0's maximum speed cut by 30 % (and, harder, by 50 %). The mixer knows the limit (as
    from ESC telemetry) and redistributes. At 0.7 the limit is above the 0.60 ω_max hover speed,
    so hover does not touch it; the brisk climb (see ``BRISK``) is what makes it bind. At 0.5 it
    binds in hover too (below the hover speed: the other five make up its thrust and torque).

    Checked: hover altitude within 5 cm for 10 s after a 2 s settle; the brisk climb tracked
    within the 0.3 m RMS floor (measured 0.051 m at 0.7, 0.048 m at 0.5) with tilt < 30°; and
    the limit really binds: rotor 0's command sits at its limit for ≥ 0.25 s of the climb
    (measured 0.52 s = 4 % of the 13 s at 0.7; all of it at 0.5), so the tracking is achieved
    *by* redistribution, not by never needing the lost speed."""
    with World() as w:
        v = Vehicle(w, "zf_f1200", "zf", (0.0, 0.0, 10.0))
        v.set_rotor_limit(0, factor)
        w.step(2 * 240)
        _, pos, tilt = _fly(w, [v], 10.0)
        assert np.abs(pos["zf"][:, 2] - 10.0).max() < 0.05
        # the cut is a step failure at t = 0 (the rotor slows at once); its roll/pitch transient
        # moves the hexacopter sideways a few cm before the integrators take the new trim
        horizontal = np.linalg.norm(pos["zf"][:, :2], axis=1)
        assert horizontal.max() < 0.10 and horizontal[-1] < 0.02
        limit = factor * v.airframe.omega_max
        if factor < 0.6:
            assert v.rotor_speeds[0] == pytest.approx(limit, rel=1e-6)
        else:
            assert v.rotor_speeds[0] < 0.9 * limit  # hover leaves the 0.7 limit untouched
        v.set_trajectory(BRISK)
        times, pos, tilt, cmd0 = _fly_probing(w, v, BRISK.duration,
                                              lambda veh: veh.rotors.command[0])
        saturated = cmd0 >= limit * (1.0 - 1e-9)
        assert saturated.sum() * w.dt >= 0.25
        want = np.array([BRISK.sample(t - times[0] + w.dt).position for t in times])
        assert math.sqrt(np.mean(np.sum((pos - want) ** 2, axis=1))) < 0.3
        assert tilt.max() < math.radians(30.0)


def _efficiency_offset_oracle(af, rotor, factor):
    """Predicted steady horizontal position offset (m) of a hovering vehicle whose rotor
    ``rotor`` makes ``factor`` × its nominal thrust while the controller allocates with the
    nominal ``kf``. Derived from the documented control equations (testbed.sim.control), not run:

    * the true allocation has rotor i's thrust rows scaled by its efficiency; at rest and level
      the commanded wrench w must give true thrust m g and zero torque:
      ``(A_true A⁺) w = [m g, 0, 0, 0]``;
    * the rate loop is P-only, so a torque command τ needs a rate command τ / (J K_rate) and, the
      body being at rest, an attitude error e_R = -ω_cmd / K_att: the desired attitude is tilted by
      θ = asin |e_R,xy| while the body stays level;
    * that desired tilt is a horizontal acceleration command a_h = T tan θ / m; the horizontal
      integrator supplies at most ``vel_i_limit`` of it, the rest comes from the P-P chain,
      ``Kv Kp Δp``: the offset is Δp = (a_h − vel_i_limit) / (Kv Kp) when a_h exceeds the limit
      (0 otherwise: the integrator then absorbs it all).
    """
    from testbed.sim.mixer import allocation_matrix

    g = af.gains
    a = allocation_matrix(af.rotor_positions, af.rotor_spin, af.kf, af.km)
    a_true = a.copy()
    a_true[:3, rotor] *= factor
    wrench = np.linalg.solve(a_true @ np.linalg.pinv(a), [af.mass * G, 0.0, 0.0, 0.0])
    e_r = -wrench[1:] / (np.diag(af.inertia) * np.array(g.rate_p)) / np.array(g.att_p)
    a_h = wrench[0] * math.tan(math.asin(math.hypot(e_r[0], e_r[1]))) / af.mass
    return max(a_h - g.vel_i_limit, 0.0) / (g.vel_p[0] * g.pos_p[0])


@pytest.mark.slow
def test_hexacopter_with_an_unknown_thrust_loss_holds_altitude_but_not_position():
    """Plain-meaning fault: rotor 0's propeller makes 30 % less thrust (kf × 0.7) and nobody
    tells the controller or mixer (``Vehicle.set_rotor_efficiency``). What the shipped gains do:

    * Altitude: the vertical integrator (Ki 0.3 /s²) absorbs the 5 % thrust loss: after a 0.36 m
      sag the altitude is back within 5 cm from 15 s on (measured 4.6 cm over 15-20 s, 0.1 mm at
      the end of 60 s) and within 1 cm over the last 10 s.
    * Position: it does **not** hold. The weak rotor's roll/pitch torque, through the P-only rate
      loop, becomes a steady 17.7° desired-attitude tilt (the body itself is level), i.e. a
      3.3 m/s² horizontal acceleration command; the horizontal integrator clamps at its
      ``vel_i_limit`` of 2 m/s², so the P-P chain holds the rest with a steady offset
      (3.32 − 2) / (Kv Kp) = 1.37 m. The test checks the measured offset against that prediction
      (:func:`_efficiency_offset_oracle`) within 1 cm (the residual transient after 60 s is
      < 1 mm; 1 cm covers the 17.7° small-angle-free asin/tan evaluation and PyBullet's
      integration), and that the integrator is indeed at its clamp.
    * Tracking the smooth paper-like climb from that state: altitude RMS stays within the
      0.3 m floor (measured 0.13 m: the vertical integrator keeps up), but the 3-D RMS is
      1.81 m — the 0.3 m floor is NOT met; about the steady offset it is 0.61 m, asserted < 0.8 m
      (measured with a 30 % margin: the torque deficit grows with the climb's extra thrust and
      the clamped integrator cannot follow, so the offset swings by up to 1.7 m).
    """
    ref = SmoothClimb((0.0, 0.0, 10.0), (2.5, 0.0, 2.5))
    with World() as w:
        v = Vehicle(w, "zf_f1200", "zf", (0.0, 0.0, 10.0))
        v.set_rotor_efficiency(0, 0.7)
        _, pos, _ = _fly(w, [v], 60.0)
        z_err = np.abs(pos["zf"][:, 2] - 10.0)
        assert z_err[15 * 240:].max() < 0.05 and z_err[-10 * 240:].max() < 0.01
        assert v.controller.integral[2] > 0.0  # the vertical integrator carries the lost thrust
        offset = pos["zf"][-1] - [0.0, 0.0, 10.0]
        predicted = _efficiency_offset_oracle(v.airframe, 0, 0.7)
        assert predicted > 1.0  # the fault is beyond what the integrator can absorb
        assert np.hypot(offset[0], offset[1]) == pytest.approx(predicted, abs=0.01)
        assert math.hypot(*v.controller.integral[:2]) == pytest.approx(
            v.airframe.gains.vel_i_limit, rel=1e-6)
        v.set_trajectory(ref)
        times, pos, tilt = _fly(w, [v], ref.duration)
        err = pos["zf"] - np.array([ref.sample(t - times[0] + w.dt).position for t in times])
        assert math.sqrt(np.mean(err[:, 2] ** 2)) < 0.3
        assert math.sqrt(np.mean(np.sum((err - offset) ** 2, axis=1))) < 0.8
        assert tilt["zf"].max() < math.radians(30.0)


def test_rotor_efficiency_hook_scales_only_that_rotors_thrust_and_refuses_bad_input():
    """Open loop, rotors held at one speed: rotor 2 at efficiency 0.7 makes 0.7 × kf ω² and the
    others the nominal kf ω² (the model's definition); the yaw torque is unchanged."""
    from testbed.errors import ConfigError

    with World() as w:
        v = Vehicle(w, "zf_f1200", "zf", (0.0, 0.0, 10.0))
        omega = np.full(v.airframe.n_rotors, 0.6 * v.airframe.omega_max)
        v.set_rotor_command(omega)
        v.rotors.omega[:] = omega
        yaw_before = v.rotors.yaw_torque()
        v.set_rotor_efficiency(2, 0.7)
        want = np.full(v.airframe.n_rotors, v.airframe.kf * omega[0] ** 2)
        want[2] *= 0.7
        np.testing.assert_allclose(v.rotor_thrusts(), want, rtol=1e-12)
        assert v.rotors.yaw_torque() == yaw_before
        for i, f in ((6, 0.7), (-1, 0.7), (0, 0.0), (0, 1.2), (0, float("nan"))):
            with pytest.raises(ConfigError, match="rotor"):
                v.set_rotor_efficiency(i, f)


def test_two_vehicles_fly_the_paper_formation_together():
    """M300 at 15 m, ZF-F1200 8 m behind at 10 m; both run forward and climb (2 / 2.5 m/s).
    Each tracks within 0.3 m RMS while the other flies in the same world."""
    refs = {"m300": SmoothClimb((0.0, 0.0, 15.0), (2.0, 0.0, 2.0)),
            "zf": SmoothClimb((-8.0, 0.0, 10.0), (2.5, 0.0, 2.5))}
    with World() as w:
        vs = [Vehicle(w, "m300", "m300", refs["m300"].start, trajectory=refs["m300"]),
              Vehicle(w, "zf_f1200", "zf", refs["zf"].start, trajectory=refs["zf"])]
        times, pos, _ = _fly(w, vs, 12.0)
        for name, ref in refs.items():
            want = np.array([ref.sample(t).position for t in times])
            assert math.sqrt(np.mean(np.sum((pos[name] - want) ** 2, axis=1))) < 0.3


def _wrench_oracle(af, ref, p, v, rot, w_body, dt, jerk):
    """The controller's documented equations (testbed.sim.control docstring) in plain numpy."""
    g = af.gains
    corr = np.array(g.pos_p) * (ref.position - p)
    h = np.hypot(*corr[:2])
    if h > g.max_speed_xy:
        corr[:2] *= g.max_speed_xy / h
    corr[2] = np.clip(corr[2], -g.max_speed_z, g.max_speed_z)
    ev = ref.velocity + corr - v
    integral = np.clip(np.array(g.vel_i) * ev * dt, -g.vel_i_limit, g.vel_i_limit)
    acc = ref.acceleration + np.array(g.vel_p) * ev + integral
    f = af.mass * (acc + np.array([0.0, 0.0, G])) + rot @ np.diag(af.drag) @ rot.T @ v
    f[2] = max(f[2], 0.1 * af.mass * G)
    if np.hypot(*f[:2]) > f[2] * math.tan(g.max_tilt):
        f[:2] *= f[2] * math.tan(g.max_tilt) / np.hypot(*f[:2])
    b3 = f / np.linalg.norm(f)
    b2 = np.cross(b3, [math.cos(ref.yaw), math.sin(ref.yaw), 0.0])
    b2 /= np.linalg.norm(b2)
    rd = np.column_stack([np.cross(b2, b3), b2, b3])
    thrust = max(f @ rot[:, 2], 0.0)
    skew = rd.T @ rot - rot.T @ rd
    e_r = 0.5 * np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
    fdot = af.mass * jerk
    b3dot = (fdot - (b3 @ fdot) * b3) / np.linalg.norm(f)
    w_d = np.array([-(rd[:, 1] @ b3dot), rd[:, 0] @ b3dot, 0.0])
    rate = np.clip(-np.array(g.att_p) * e_r + rot.T @ rd @ w_d, -np.array(g.max_rate),
                   np.array(g.max_rate))
    j = af.inertia
    tau = j @ (np.array(g.rate_p) * (rate - w_body)) + np.cross(w_body, j @ w_body)
    return np.array([thrust, *tau]), rate


@pytest.mark.parametrize("name", FRAMES)
def test_controller_scalar_code_matches_a_numpy_transcription_of_its_equations(name, rng):
    from scipy.spatial.transform import Rotation

    from testbed.sim.airframe import load_airframe
    from testbed.sim.control import CascadedController

    af = load_airframe(name)
    for _ in range(40):
        ctrl = CascadedController(af, gravity=G)
        ref = Setpoint(rng.normal(0, 3, 3), rng.normal(0, 2, 3), rng.normal(0, 2, 3),
                             float(rng.uniform(-math.pi, math.pi)))
        p, v = rng.normal(0, 3, 3), rng.normal(0, 2, 3)
        rot = Rotation.from_rotvec(rng.normal(0, 0.4, 3)).as_matrix()
        w_body, jerk = rng.normal(0, 0.5, 3), rng.normal(0, 3, 3)
        ctrl.update(ref, p, v, rot, w_body, 1 / 240, np.full(af.n_rotors, af.omega_max), jerk)
        wrench, rate = _wrench_oracle(af, ref, p, v, rot, w_body, 1 / 240, jerk)
        assert np.allclose(ctrl.last_wrench, wrench, rtol=1e-9, atol=1e-9)
        assert np.allclose(ctrl.last_rate_cmd, rate, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_paper_scenario_all_ten_trials_are_tracked():
    """The real paper scenario (testbed.sim.trajectories.paper): 10 trials, M300 and ZF-F1200 in one
    world from drawn initial locations and headings. Each vehicle tracks its reference within the
    0.3 m RMS floor and 0.3 m worst case (measured: ≤ 0.05 m RMS, ≤ 0.12 m worst; 0.3 m is well
    under the paper's 0.68 m 90th-percentile ranging error, so tracking error cannot dominate the
    ranging experiments built on this scenario), never tilts past 30° (peak reference
    acceleration 3.3 m/s² needs ~19°), keeps its heading within 0.02 rad (1.1°; the references
    fly straight along the heading and the yaw loop holds it: measured < 1e-4 rad in every
    trial), and ends within 5 cm of the final hover point after 2 s."""
    from testbed.sim.trajectories import paper_scenario

    for trial in paper_scenario(10, seed=0):
        with World() as w:
            vs = [Vehicle(w, sv.airframe, sv.name, sv.position, yaw=sv.yaw,
                          trajectory=sv.trajectory) for sv in trial.vehicles]
            times, pos, tilt = _fly(w, vs, trial.duration + 2.0)
            for sv, v in zip(trial.vehicles, vs, strict=True):
                want = np.array([sv.trajectory.sample(t).position for t in times])
                err = np.linalg.norm(pos[sv.name] - want, axis=1)
                assert math.sqrt(np.mean(err**2)) < 0.3, (trial.index, sv.name)
                assert err.max() < 0.3, (trial.index, sv.name)
                assert tilt[sv.name].max() < math.radians(30.0)
                yaw_err = (v.state().yaw - sv.yaw + math.pi) % (2 * math.pi) - math.pi
                assert abs(yaw_err) < 0.02
                assert np.linalg.norm(pos[sv.name][-1] - sv.trajectory.end) < 0.05


def test_outer_loops_may_run_slower_than_physics_and_bad_rates_are_refused():
    """control_hz = 120 (every 2nd physics step, zero-order hold) still tracks the smooth
    manoeuvre within the floor; a rate that does not divide 240 Hz is refused."""
    from testbed.errors import ConfigError
    from testbed.sim.airframe import load_airframe

    af = load_airframe("m300")
    slow = dataclasses.replace(af, gains=dataclasses.replace(af.gains, control_hz=120.0))
    ref = SmoothClimb((0.0, 0.0, 10.0), (2.5, 0.0, 2.5))
    with World() as w:
        v = Vehicle(w, slow, "m300", ref.start, trajectory=ref)
        times, pos, _ = _fly(w, [v], ref.duration)
        want = np.array([ref.sample(t).position for t in times])
        assert math.sqrt(np.mean(np.sum((pos["m300"] - want) ** 2, axis=1))) < 0.3
        odd = dataclasses.replace(af, gains=dataclasses.replace(af.gains, control_hz=100.0))
        import pybullet as pb

        bodies = pb.getNumBodies(physicsClientId=w.client)
        with pytest.raises(ConfigError, match="control_hz"):
            Vehicle(w, odd, "odd", (5.0, 0.0, 10.0))
        assert "odd" not in w and pb.getNumBodies(physicsClientId=w.client) == bodies
