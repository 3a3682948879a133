"""Waypoint trajectories: pass through the points on time, continuous velocity and acceleration."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.errors import ConfigError
from testbed.sim.trajectories import WaypointTrajectory

POINTS = np.array([[0, 0, 10], [20, 5, 12], [25, 30, 20], [0, 40, 15], [-10, 0, 10.0]])


def _dense(traj, dt):
    ts = np.arange(0.0, traj.duration, dt)
    pts = [traj.sample(t) for t in ts]
    return ts, np.array([p.position for p in pts]), np.array([p.velocity for p in pts]), \
        np.array([p.acceleration for p in pts])


def test_passes_through_waypoints_at_their_times():
    times = [0.0, 6.0, 13.0, 20.0, 30.0]
    traj = WaypointTrajectory(POINTS, times=times)
    assert traj.duration == 30.0
    for t, p in zip(times, POINTS, strict=True):
        np.testing.assert_allclose(traj.sample(t).position, p, atol=1e-9)
    np.testing.assert_array_equal(traj.sample(-1).position, POINTS[0])
    np.testing.assert_array_equal(traj.sample(99).position, POINTS[-1])
    assert np.all(traj.sample(0).velocity == 0) and np.all(traj.sample(30).velocity == 0)


def test_velocity_and_acceleration_are_continuous_and_consistent():
    traj = WaypointTrajectory(POINTS, speeds=4.0)
    # Knot limits from both sides agree (continuity of velocity and acceleration).
    for tk in traj.times[1:-1]:
        lo, hi = traj.sample(tk - 1e-9), traj.sample(tk + 1e-9)
        np.testing.assert_allclose(lo.velocity, hi.velocity, atol=1e-6)
        np.testing.assert_allclose(lo.acceleration, hi.acceleration, atol=1e-5)
        assert np.linalg.norm(lo.velocity) > 0.5  # flies through, does not stop
    # Oracle: central differences of the sampled position / velocity.
    dt = 1e-3
    ts, pos, vel, acc = _dense(traj, dt)
    fd_v = (pos[2:] - pos[:-2]) / (2 * dt)
    fd_a = (vel[2:] - vel[:-2]) / (2 * dt)
    # Error of a central difference ≤ dt²/6 · max|next derivative|. The jerk bound is read off the
    # sampled acceleration's differences (+10 %, + rounding). The jerk jumps at the knots (the
    # quintics are C², not C³), so the acceleration check uses samples ≥ 2 dt from a knot, with
    # the snap bound from the second differences there.
    jerk = np.max(np.linalg.norm(np.diff(acc, axis=0), axis=1)) / dt
    assert np.max(np.abs(fd_v - vel[1:-1])) < 1.1 * jerk * dt**2 / 6 + 1e-9
    away = np.min(np.abs(ts[1:-1, None] - traj.times[None, :]), axis=1) > 2 * dt
    snap = np.linalg.norm(acc[2:] - 2 * acc[1:-1] + acc[:-2], axis=1) / dt**2
    assert np.max(np.abs(fd_a - acc[1:-1])[away]) < 1.1 * np.max(snap[away]) * dt**2 / 6 + 1e-9


def test_stop_at_waypoints_is_minimum_jerk_between_rests():
    traj = WaypointTrajectory(POINTS[:3], times=[0.0, 5.0, 9.0], stop_at_waypoints=True)
    assert np.all(np.abs(traj.sample(5.0).velocity) < 1e-9)
    # Oracle: Flash & Hogan's minimum-jerk rest-to-rest move, p0 + (p1 − p0)(10τ³ − 15τ⁴ + 6τ⁵).
    for t in np.linspace(5.0, 9.0, 17):
        tau = (t - 5.0) / 4.0
        expect = POINTS[1] + (POINTS[2] - POINTS[1]) * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
        np.testing.assert_allclose(traj.sample(t).position, expect, atol=1e-9)


def test_speeds_set_segment_durations_and_yaw_turns_the_short_way():
    traj = WaypointTrajectory(POINTS[:2], speeds=2.0, yaws=np.radians([170.0, -170.0]))
    chord = np.linalg.norm(POINTS[1] - POINTS[0])
    assert traj.duration == pytest.approx(chord / 2.0)
    mid = traj.sample(traj.duration / 2).yaw
    assert abs(abs(mid) - np.pi) < 1e-9  # through 180°, not through 0°


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"points": [[0, 0, 0]], "speeds": 1.0}, "N >= 2"),
        ({"points": POINTS, "speeds": 1.0, "times": [0, 1, 2, 3, 4]}, "exactly one"),
        ({"points": POINTS}, "exactly one"),
        ({"points": POINTS, "times": [0, 1, 1, 3, 4]}, "strictly increasing"),
        ({"points": POINTS, "times": [1, 2, 3, 4, 5]}, "start at 0"),
        ({"points": POINTS, "speeds": -1.0}, "speeds"),
        ({"points": [[0, 0, 0], [0, 0, 0]], "speeds": 1.0}, "coincide"),
        ({"points": [[0, 0, np.nan], [0, 0, 1]], "speeds": 1.0}, "finite"),
    ],
)
def test_bad_waypoints_are_refused(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        WaypointTrajectory(**kwargs)
