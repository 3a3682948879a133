"""Waypoint lists as smooth, time-parametrised trajectories (one quintic polynomial per segment).

Each segment between waypoints ``p_i`` and ``p_{i+1}`` is the quintic polynomial that matches
position, velocity and acceleration at both ends (quintic Hermite interpolation). Knot
accelerations are zero; knot velocities are zero at the first and last waypoint (and at every
waypoint with ``stop_at_waypoints=True``, which makes each segment a minimum-jerk rest-to-rest
move); at interior waypoints they are the derivative of the parabola through the neighbouring
three (time, position) pairs (a non-uniform Catmull-Rom tangent). The result has continuous
position, velocity and acceleration everywhere.

Timing: either ``times`` (arrival time at each waypoint, s, first 0, strictly increasing) or
``speeds`` (m/s, one per segment or one for all): segment duration = chord length / speed, so
``speeds`` is the mean speed along each chord; a rest-to-rest segment peaks at 15/8 of it.

Yaw: ``yaws`` (rad) per waypoint or one value for all; between waypoints it is blended with the
quintic smootherstep along the shortest turn, so yaw rate is continuous and zero at the waypoints.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from testbed.errors import ConfigError
from testbed.sim.setpoints import Setpoint
from testbed.sim.trajectories.profiles import smootherstep


def _quintic_coefficients(p0, v0, a0, p1, v1, a1, h: float) -> np.ndarray:
    """Coefficients c (6, 3), p(τ) = Σ c_k τ^k on τ ∈ [0, 1], for a segment of duration ``h`` s."""
    # Boundary conditions in τ: derivatives scale by h, h².
    c0, c1, c2 = p0, v0 * h, a0 * h * h / 2.0
    # Remaining: c3 + c4 + c5 = p1 - c0 - c1 - c2; 3c3 + 4c4 + 5c5 = v1 h - c1 - 2c2;
    # 6c3 + 12c4 + 20c5 = a1 h² - 2c2.
    m = np.array([[1.0, 1.0, 1.0], [3.0, 4.0, 5.0], [6.0, 12.0, 20.0]])
    rhs = np.stack([p1 - c0 - c1 - c2, v1 * h - c1 - 2.0 * c2, a1 * h * h - 2.0 * c2])
    c345 = np.linalg.solve(m, rhs)
    return np.vstack([c0, c1, c2, c345])


class WaypointTrajectory:
    """Smooth trajectory through ``points`` (N, 3) ENU m, N ≥ 2.

    Give exactly one of ``times`` (N,) s or ``speeds`` (scalar or (N−1,) m/s). ``yaws``: scalar or
    (N,) rad. ``sample(t)`` holds the first point before 0 and the last point (at rest) after
    :attr:`duration`.
    """

    def __init__(
        self,
        points: Sequence[Sequence[float]] | np.ndarray,
        *,
        speeds: float | Sequence[float] | None = None,
        times: Sequence[float] | None = None,
        yaws: float | Sequence[float] = 0.0,
        stop_at_waypoints: bool = False,
    ):
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise ConfigError(f"waypoints: expected an (N, 3) array with N >= 2, got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ConfigError("waypoints: points must be finite")
        n = len(pts)
        if (speeds is None) == (times is None):
            raise ConfigError("waypoints: give exactly one of speeds or times")
        if times is not None:
            knots = np.asarray(times, dtype=float)
            if knots.shape != (n,):
                raise ConfigError(f"waypoints: times must have {n} values, got {knots.shape}")
            if not np.all(np.isfinite(knots)) or knots[0] != 0.0:
                raise ConfigError("waypoints: times must be finite and start at 0")
            if np.any(np.diff(knots) <= 0):
                raise ConfigError("waypoints: times must be strictly increasing")
        else:
            sp = np.broadcast_to(np.asarray(speeds, dtype=float), (n - 1,))
            if not np.all(np.isfinite(sp)) or np.any(sp <= 0):
                raise ConfigError(f"waypoints: speeds must be finite and > 0, got {sp}")
            lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            if np.any(lengths == 0):
                raise ConfigError("waypoints: consecutive points coincide; give times instead")
            knots = np.concatenate([[0.0], np.cumsum(lengths / sp)])
        yaw = np.broadcast_to(np.asarray(yaws, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(yaw)):
            raise ConfigError("waypoints: yaws must be finite")
        # Shortest turn between consecutive yaws.
        yaw = yaw[0] + np.concatenate([[0.0], np.cumsum(np.angle(np.exp(1j * np.diff(yaw))))])

        h = np.diff(knots)
        vel = np.zeros_like(pts)
        if not stop_at_waypoints and n > 2:
            s_prev = (pts[1:-1] - pts[:-2]) / h[:-1, None]
            s_next = (pts[2:] - pts[1:-1]) / h[1:, None]
            w = h[:-1, None] + h[1:, None]
            vel[1:-1] = (s_prev * h[1:, None] + s_next * h[:-1, None]) / w
        zero = np.zeros(3)
        self.points = pts
        self.times = knots
        self.yaws = yaw
        self.knot_velocities = vel
        self._coef = np.stack([
            _quintic_coefficients(pts[i], vel[i], zero, pts[i + 1], vel[i + 1], zero, h[i])
            for i in range(n - 1)
        ])  # (N-1, 6, 3)
        self.duration = float(knots[-1])

    def sample(self, t: float) -> Setpoint:
        t = float(t)
        if t <= 0.0 or t >= self.duration:
            k = 0 if t <= 0.0 else -1
            yaw = float(np.angle(np.exp(1j * self.yaws[k])))
            return Setpoint(self.points[k].copy(), np.zeros(3), np.zeros(3), yaw)
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        h = self.times[i + 1] - self.times[i]
        tau = (t - self.times[i]) / h
        c = self._coef[i]
        k = np.arange(6)
        pos = (tau ** k) @ c
        dk = k[1:] * tau ** (k[1:] - 1)
        vel = dk @ c[1:] / h
        ddk = k[2:] * (k[2:] - 1) * tau ** (k[2:] - 2)
        acc = ddk @ c[2:] / (h * h)
        s, _, _ = smootherstep(tau)
        yaw = self.yaws[i] + float(s) * (self.yaws[i + 1] - self.yaws[i])
        return Setpoint(pos, vel, acc, float(np.angle(np.exp(1j * yaw))))
