"""Laser range finder of the M300's Zenmuse H20 gimbal: the paper's reference distance.

A ray is cast in the PyBullet world from the LRF along a direction (the camera boresight, or
towards a target when the gimbal tracks it); the first body hit, other than the carrying
vehicle, gives the true range — to that body's *surface*, as a real LRF measures, not to its
centre. Noise: ``D̂ = D + σ(D)·w``, w ~ N(0, 1), with

    σ(D) = (a + b·D) / k,     a = 0.2 m, b = 0.15 %   (DJI Zenmuse H20 spec: ±(0.2 m + 0.15 %·D))

DJI does not say what "±" covers; we read it as a two-sided 95 % bound, k = 1.96 (assumption;
set ``bound_sigma_factor`` = 1 to read it as one σ). Outside 3–1200 m (H20 spec) or without a hit
there is no return (range NaN). The physics ground truth stays the primary reference; the LRF
reproduces the paper's measurement chain.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from testbed.errors import ConfigError
from testbed.sensing.radar import first_hits
from testbed.sim.world import World


@dataclasses.dataclass(frozen=True)
class LrfConfig:
    """H20 laser range finder figures (spec values, except where marked as assumptions)."""

    min_range_m: float = 3.0  # H20 spec
    max_range_m: float = 1200.0  # H20 spec
    accuracy_const_m: float = 0.2  # H20 spec: ±(0.2 m + 0.15 %·D)
    accuracy_fraction: float = 0.0015
    bound_sigma_factor: float = 1.96  # assumption: the ± is a 95 % bound
    update_hz: float = 10.0  # assumption: H20 LRF refresh rate is not published
    mount_offset_m: tuple[float, float, float] = (0.15, 0.0, -0.25)  # body FLU, assumption:
    # the H20 hangs under the M300's nose

    def __post_init__(self) -> None:
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError(
                f"lrf: need 0 <= min_range_m < max_range_m, got {self.min_range_m}, "
                f"{self.max_range_m}"
            )
        for name in ("accuracy_const_m", "accuracy_fraction"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"lrf.{name} must be >= 0, got {getattr(self, name)}")
        if not self.bound_sigma_factor > 0:
            raise ConfigError(f"lrf.bound_sigma_factor must be > 0, got {self.bound_sigma_factor}")
        if not self.update_hz > 0:
            raise ConfigError(f"lrf.update_hz must be > 0, got {self.update_hz}")

    def sigma(self, d: np.ndarray | float) -> np.ndarray:
        """Range noise σ (m) at true range(s) ``d`` (m), same shape."""
        d = np.asarray(d, dtype=float)
        return (self.accuracy_const_m + self.accuracy_fraction * d) / self.bound_sigma_factor


@dataclasses.dataclass(frozen=True)
class LrfMeasurement:
    """One LRF shot at time ``t`` (s) from ``observer``. ``range_m`` is NaN without a return.
    Evaluation fields: ``target`` the vehicle aimed at (None for a boresight shot), ``hit`` the
    owner of the body the beam hit (None: nothing or an unowned body), ``true_range_m`` the
    noiseless range to that surface (NaN without a hit)."""

    t: float
    observer: str
    range_m: float
    target: str | None
    hit: str | None
    true_range_m: float


class LaserRangeFinder:
    """An LRF carried by vehicle ``observer`` (body ``observer_body`` never blocks its beam)."""

    def __init__(self, config: LrfConfig, observer: str, observer_body: int | None,
                 rng: np.random.Generator):
        self.config = config
        self.observer = observer
        self.observer_body = observer_body
        self.rng = rng

    def measure_along(self, world: World, t: float, origin: np.ndarray, direction: np.ndarray,
                      target: str | None = None) -> LrfMeasurement:
        """Shoot from ENU ``origin`` (3,) m along ``direction`` (3,) (any length > 0).

        Raises ``ConfigError`` naming the input when ``origin`` or ``direction`` is not a finite
        (3,) vector or the direction has zero length."""
        o = np.asarray(origin, dtype=float)
        u = np.asarray(direction, dtype=float)
        if o.shape != (3,) or not np.isfinite(o).all():
            raise ConfigError(f"lrf: origin must be a finite (3,) ENU vector, got {origin!r}")
        n = float(np.linalg.norm(u)) if u.shape == (3,) else math.nan
        if not (math.isfinite(n) and n > 0):
            raise ConfigError(f"lrf: direction must be a finite (3,) vector with |dir| > 0, "
                              f"got {direction!r}")
        u = u / n
        skip = [] if self.observer_body is None else [self.observer_body]
        body, dist = first_hits(world.client, o[None], (o + self.config.max_range_m * u)[None],
                                skip)
        true = float(dist[0])
        hit = world.owner_of(int(body[0])) if body[0] >= 0 else None
        if not (self.config.min_range_m <= true <= self.config.max_range_m):
            return LrfMeasurement(t, self.observer, math.nan, target, hit,
                                  true if math.isfinite(true) else math.nan)
        noisy = true + float(self.config.sigma(true)) * float(self.rng.standard_normal())
        return LrfMeasurement(t, self.observer, noisy, target, hit, true)

    def measure_towards(self, world: World, t: float, origin: np.ndarray,
                        target_position: np.ndarray, target: str) -> LrfMeasurement:
        """Shoot from ``origin`` towards ``target_position`` (ENU m): the gimbal tracks
        ``target``. ``hit`` tells whether the beam reached it or something in between.
        Raises ``ConfigError`` for a ``target_position`` that is not a finite (3,) vector, and
        as :meth:`measure_along` does for the origin and the resulting direction."""
        p = np.asarray(target_position, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ConfigError(f"lrf: target_position of {target!r} must be a finite (3,) ENU "
                              f"vector, got {target_position!r}")
        o = np.asarray(origin, dtype=float)
        d = p - o if o.shape == (3,) else np.full(3, math.nan)
        return self.measure_along(world, t, o, d, target)
