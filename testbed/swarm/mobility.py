"""3-D random waypoint mobility for a UAV swarm, vectorised over all nodes, started stationary.

Model (Johnson & Maltz 1996; the paper's §IV-B after TARRAQ): each node picks a destination
uniformly in the box ``[0, Lx] × [0, Ly] × [0, Lz]`` and a speed uniformly in ``[v_min, v_max]``,
flies there in a straight line at that constant speed, pauses ``pause_s`` and repeats.
``v_min > 0`` is required: with a zero minimum speed the time-average speed decays to zero
forever (Yoon, Liu & Noble, "Random waypoint considered harmful", INFOCOM 2003).

Non-stationary start, and the remedy implemented here: a node started at a uniform position with
a uniform speed is *not* in the model's steady state (steady-state nodes crowd the centre and
are slow more often, since slow legs last longer). We draw the initial state from the stationary
distribution (Navidi & Camp, "Stationary distributions for the random waypoint mobility model",
IEEE TMC 3(1), 2004):

- with probability ``P_pause = p / (p + E[L]·E[1/V])`` the node is paused at a uniform waypoint
  with a residual pause uniform in ``[0, p]`` (``E[L]``: mean distance between two uniform points
  of the box, by Gauss–Legendre quadrature; ``E[1/V] = ln(v_max/v_min)/(v_max − v_min)``);
- otherwise it is moving on a leg (A, B) drawn with density proportional to its length |AB|
  (rejection sampling: uniform pairs accepted with probability |AB| / box diagonal), at a point
  uniform along the leg, heading for B, at a speed drawn from the stationary speed law
  ``f(v) ∝ 1/v`` on ``[v_min, v_max]`` (inverse CDF ``v = v_min (v_max/v_min)^U``).

The stationary mean speed of the moving nodes is then ``(v_max − v_min) / ln(v_max/v_min)``
(≈ 10.82 m/s for 5–20 m/s) from t = 0 on. ``init="uniform"`` gives the naive start (uniform
position and speed), kept for comparison only.

The draws of a new leg — a waypoint uniform in the box and a speed uniform in
``[v_min, v_max]`` — are :class:`WaypointDraws`', shared with the steering random waypoint of
the feature-level synthetic swarm (:mod:`testbed.experiments.synthetic_swarm`).

Kinematics are exact along each leg: the state is advanced leg by leg (all nodes at once with
numpy) and positions are interpolated linearly within the current leg. Queries must come in
non-decreasing time order (the simulator's clock); earlier times raise :class:`MobilityError`.
Units: m, s, m/s. Arrays: positions and velocities ``(n, 3)`` in the world ENU frame with the box
corner at the origin.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from testbed.swarm.errors import MobilityError


@dataclasses.dataclass(frozen=True)
class RandomWaypointConfig:
    """Random waypoint parameters (the paper's §IV-B large-scale scenario by default).

    - ``box_m`` = (600, 600, 150) m: the paper's simulation region.
    - ``v_min`` = 5 m/s: the paper's lowest speed. Must be > 0 (see the module docstring).
    - ``v_max`` = 20 m/s: the paper varies the highest speed from 20 to 60 m/s.
    - ``pause_s`` = 0 s: assumption — the paper gives no pause time.
    - ``init`` = "stationary": Navidi & Camp stationary start; "uniform" is the naive start.
    """

    box_m: tuple[float, float, float] = (600.0, 600.0, 150.0)
    v_min: float = 5.0
    v_max: float = 20.0
    pause_s: float = 0.0
    init: str = "stationary"

    def __post_init__(self) -> None:
        if len(self.box_m) != 3 or not all(math.isfinite(a) and a > 0 for a in self.box_m):
            raise MobilityError(f"mobility.box_m must be three finite lengths > 0 m, got "
                                f"{self.box_m}")
        if not (math.isfinite(self.v_min) and self.v_min > 0):
            raise MobilityError(f"mobility.v_min must be > 0 m/s (a zero minimum speed never "
                                f"reaches a steady state), got {self.v_min}")
        if not (math.isfinite(self.v_max) and self.v_max >= self.v_min):
            raise MobilityError(f"mobility.v_max must be >= v_min = {self.v_min} m/s, got "
                                f"{self.v_max}")
        if not (math.isfinite(self.pause_s) and self.pause_s >= 0):
            raise MobilityError(f"mobility.pause_s must be >= 0 s, got {self.pause_s}")
        if self.init not in ("stationary", "uniform"):
            raise MobilityError(f"mobility.init must be 'stationary' or 'uniform', got "
                                f"{self.init!r}")


def stationary_mean_speed(v_min: float, v_max: float) -> float:
    """Mean speed (m/s) of moving nodes in steady state: (v_max − v_min)/ln(v_max/v_min)."""
    if v_max == v_min:
        return float(v_min)
    return (v_max - v_min) / math.log(v_max / v_min)


def mean_leg_length(box_m: tuple[float, float, float], order: int = 48) -> float:
    """Mean distance (m) between two independent uniform points of the box ``box_m`` (m).

    Each coordinate difference |X − Y| on [0, a] has density 2(a − d)/a²; the mean of the
    Euclidean norm is integrated with an ``order``-point Gauss–Legendre rule per axis.
    """
    x, w = np.polynomial.legendre.leggauss(order)
    axes, weights = [], []
    for a in box_m:
        d = 0.5 * a * (x + 1.0)
        axes.append(d)
        weights.append(0.5 * a * w * 2.0 * (a - d) / a**2)
    d1, d2, d3 = np.meshgrid(*axes, indexing="ij")
    w3 = weights[0][:, None, None] * weights[1][None, :, None] * weights[2][None, None, :]
    return float(np.sum(w3 * np.sqrt(d1**2 + d2**2 + d3**2)))


class WaypointDraws:
    """The random waypoint model's draws from ``rng``: waypoints uniform in the box ``box_m``
    (m, corner at the origin) and leg speeds uniform in ``[v_min, v_max]`` (m/s). Every
    random-waypoint generator of the testbed takes its waypoints and speeds from here, so one
    stream of draws gives the same legs whichever consumes it."""

    def __init__(self, rng: np.random.Generator, box_m, v_min: float, v_max: float):
        self.rng = rng
        self.box = np.asarray(box_m, dtype=float)
        self.v_min, self.v_max = v_min, v_max

    def points(self, k: int) -> np.ndarray:
        """``k`` waypoints ``(k, 3)`` (m) uniform in the box."""
        return self.rng.random((k, 3)) * self.box

    def speeds(self, k: int) -> np.ndarray:
        """``k`` speeds ``(k,)`` (m/s) uniform in ``[v_min, v_max]``."""
        return self.v_min + (self.v_max - self.v_min) * self.rng.random(k)


class RandomWaypoint:
    """Random waypoint state of ``n`` nodes; query :meth:`positions` / :meth:`velocities` at t.

    ``rng`` supplies every draw (initial state and all later legs), so the same seed gives the
    same paths bit for bit. Time starts at 0 s.
    """

    def __init__(self, n: int, config: RandomWaypointConfig, rng: np.random.Generator):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise MobilityError(f"mobility: number of nodes must be an integer >= 1, got {n!r}")
        self.n = int(n)
        self.config = config
        self._rng = rng
        self._draws = WaypointDraws(rng, config.box_m, config.v_min, config.v_max)
        self._box = self._draws.box
        self._t = 0.0
        self._pos_cache: tuple[float, np.ndarray] | None = None
        self._vel_cache: tuple[float, np.ndarray] | None = None
        if config.init == "stationary":
            self._init_stationary()
        else:
            self._init_uniform()

    # -- initial state -------------------------------------------------------------------------
    def _set_legs(self, start, dest, speed, t_depart) -> None:
        self._start = start
        self._dest = dest
        self._speed = speed
        self._t_depart = t_depart
        self._t_arrive = t_depart + np.linalg.norm(dest - start, axis=1) / speed
        self._t_leave = self._t_arrive + self.config.pause_s

    def _init_uniform(self) -> None:
        start = self._draws.points(self.n)
        self._set_legs(start, self._draws.points(self.n), self._draws.speeds(self.n),
                       np.zeros(self.n))

    def _length_biased_legs(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``k`` legs (A, B) with density ∝ |AB| by rejection from uniform pairs."""
        diag = float(np.linalg.norm(self._box))
        a_out, b_out, have = [], [], 0
        while have < k:
            m = max(2 * (k - have), 16)
            a, b = self._draws.points(m), self._draws.points(m)
            keep = self._rng.random(m) * diag < np.linalg.norm(b - a, axis=1)
            a_out.append(a[keep])
            b_out.append(b[keep])
            have += int(keep.sum())
        return np.concatenate(a_out)[:k], np.concatenate(b_out)[:k]

    def _init_stationary(self) -> None:
        c, n = self.config, self.n
        if c.pause_s > 0:
            e_inv_v = (math.log(c.v_max / c.v_min) / (c.v_max - c.v_min)
                       if c.v_max > c.v_min else 1.0 / c.v_min)
            p_pause = c.pause_s / (c.pause_s + mean_leg_length(c.box_m) * e_inv_v)
            paused = self._rng.random(n) < p_pause
        else:
            paused = np.zeros(n, dtype=bool)
        a, b = self._length_biased_legs(n)
        u = self._rng.random((n, 1))
        start = a + u * (b - a)
        if c.v_max > c.v_min:
            speed = c.v_min * (c.v_max / c.v_min) ** self._rng.random(n)
        else:
            speed = np.full(n, c.v_min)
        self._set_legs(start, b, speed, np.zeros(n))
        if paused.any():
            k = int(paused.sum())
            w = self._draws.points(k)
            self._start[paused] = w
            self._dest[paused] = w
            self._t_arrive[paused] = 0.0
            self._t_leave[paused] = c.pause_s * self._rng.random(k)

    # -- advancing -----------------------------------------------------------------------------
    def _advance(self, t: float) -> None:
        if not math.isfinite(t):
            raise MobilityError(f"mobility: query time must be finite, got {t}")
        if t < self._t:
            raise MobilityError(f"mobility: time went backwards ({t} s after {self._t} s)")
        if t > self._t:
            self._pos_cache = self._vel_cache = None
        self._t = t
        while True:
            done = np.flatnonzero(self._t_leave < t)
            if done.size == 0:
                return
            k = done.size
            start = self._dest[done]
            dest = self._draws.points(k)
            speed = self._draws.speeds(k)
            t0 = self._t_leave[done]
            self._start[done] = start
            self._dest[done] = dest
            self._speed[done] = speed
            self._t_depart[done] = t0
            self._t_arrive[done] = t0 + np.linalg.norm(dest - start, axis=1) / speed
            self._t_leave[done] = self._t_arrive[done] + self.config.pause_s

    def _fraction(self, t: float) -> np.ndarray:
        span = self._t_arrive - self._t_depart
        with np.errstate(invalid="ignore", divide="ignore"):
            f = np.where(span > 0, (t - self._t_depart) / span, 1.0)
        return np.clip(f, 0.0, 1.0)

    def positions(self, t: float) -> np.ndarray:
        """Positions ``(n, 3)`` (m) of all nodes at time ``t`` (s, non-decreasing over calls).

        The array is read-only (it is cached for repeated queries at the same time).
        """
        t = float(t)
        if self._pos_cache is not None and self._pos_cache[0] == t:
            return self._pos_cache[1]
        self._advance(t)
        f = self._fraction(t)[:, None]
        pos = self._start + f * (self._dest - self._start)
        pos.setflags(write=False)
        self._pos_cache = (t, pos)
        return pos

    def velocities(self, t: float) -> np.ndarray:
        """Velocities ``(n, 3)`` (m/s) at time ``t`` (s); zero while a node pauses (read-only)."""
        t = float(t)
        if self._vel_cache is not None and self._vel_cache[0] == t:
            return self._vel_cache[1]
        self._advance(t)
        delta = self._dest - self._start
        length = np.linalg.norm(delta, axis=1)
        moving = (t < self._t_arrive) & (length > 0)
        v = np.zeros_like(delta)
        v[moving] = delta[moving] * (self._speed[moving] / length[moving])[:, None]
        v.setflags(write=False)
        self._vel_cache = (t, v)
        return v

    def speeds(self, t: float) -> np.ndarray:
        """Speeds ``(n,)`` (m/s) at time ``t`` (s); zero while a node pauses."""
        return np.linalg.norm(self.velocities(t), axis=1)


class StaticPositions:
    """Nodes that never move (tests, fixed topologies): same interface as :class:`RandomWaypoint`.

    ``positions_m``: ``(n, 3)`` array of positions (m).
    """

    def __init__(self, positions_m: np.ndarray):
        p = np.asarray(positions_m, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1 or not np.all(np.isfinite(p)):
            raise MobilityError(f"static positions must be a finite (n, 3) array, got shape "
                                f"{p.shape}")
        self.n = p.shape[0]
        self._p = p.copy()

    def positions(self, t: float) -> np.ndarray:
        """Positions ``(n, 3)`` (m); the same at every time ``t`` (s)."""
        return self._p

    def velocities(self, t: float) -> np.ndarray:
        """Velocities ``(n, 3)`` (m/s): zeros."""
        return np.zeros_like(self._p)

    def speeds(self, t: float) -> np.ndarray:
        """Speeds ``(n,)`` (m/s): zeros."""
        return np.zeros(self.n)
