"""Beacons: build a vehicle's beacon from its GNSS fix, and schedule broadcasts adaptively.

The wire format lives in :mod:`testbed.trust.wire`. The paper embeds IP address, longitude,
latitude, height, speed and motion direction in beacons "broadcast periodically at an adaptive
interval" after TARRAQ, without giving the rule. Ours (documented assumption, shaped after the
ETSI ITS Cooperative Awareness Message generation rules, ETSI EN 302 637-2, which send when the
position changed by 4 m, within 0.1–1 s)::

    interval = clip(D / v_rel, T_min, T_max)

where ``v_rel`` (m/s) is the largest speed of a neighbour relative to this vehicle (from the
neighbours' latest beacons and the own GNSS velocity), ``D`` = 4 m the relative displacement
allowed between two beacons, ``T_min`` = 0.1 s and ``T_max`` = 1 s (also ASTM F3411's minimum
rate for dynamic Remote ID messages, 1 Hz). With no neighbours heard, ``T_max``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from testbed.errors import ConfigError
from testbed.io.geodesy import GeodeticOrigin
from testbed.sensing.gnss import GnssFix
from testbed.trust.wire import Beacon, course_from_velocity


@dataclasses.dataclass(frozen=True)
class BeaconIntervalConfig:
    """Adaptive broadcast interval (see the module docstring for the rule and its sources)."""

    displacement_m: float = 4.0  # D: ETSI EN 302 637-2 CAM position-change trigger
    min_interval_s: float = 0.1  # T_min: ETSI CAM upper rate 10 Hz
    max_interval_s: float = 1.0  # T_max: ETSI CAM lower rate 1 Hz; F3411 dynamic messages ≥ 1 Hz
    neighbour_timeout_s: float = 3.0  # a neighbour unheard this long leaves v_rel (assumption:
    # three missed beacons at T_max)

    def __post_init__(self) -> None:
        if not self.displacement_m > 0:
            raise ConfigError(f"beacon.displacement_m must be > 0, got {self.displacement_m}")
        if not 0 < self.min_interval_s <= self.max_interval_s:
            raise ConfigError(
                "beacon intervals need 0 < min_interval_s <= max_interval_s, got "
                f"{self.min_interval_s}, {self.max_interval_s}"
            )
        if not self.neighbour_timeout_s > 0:
            raise ConfigError(
                f"beacon.neighbour_timeout_s must be > 0, got {self.neighbour_timeout_s}"
            )


def neighbourhood_relative_speed(
    own_velocity: np.ndarray, neighbour_velocities: np.ndarray
) -> float:
    """Largest |v_j − v_own| (m/s) over neighbour velocities (N, 3); 0 for N = 0."""
    nv = np.asarray(neighbour_velocities, dtype=float).reshape(-1, 3)
    if nv.shape[0] == 0:
        return 0.0
    return float(np.max(np.linalg.norm(nv - np.asarray(own_velocity, float), axis=1)))


def beacon_interval(cfg: BeaconIntervalConfig, relative_speed_m_s: float) -> float:
    """Broadcast interval (s) for the neighbourhood's relative speed (m/s, ≥ 0)."""
    if relative_speed_m_s <= 0:
        return cfg.max_interval_s
    return min(max(cfg.displacement_m / relative_speed_m_s, cfg.min_interval_s),
               cfg.max_interval_s)


class BeaconScheduler:
    """When one vehicle broadcasts: the first beacon at a random phase in [0, T_max) (so that
    vehicles do not transmit in lockstep), each next one an adaptive interval later."""

    def __init__(self, cfg: BeaconIntervalConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.next_time = float(rng.uniform(0.0, cfg.max_interval_s))
        self.seq = 0

    def poll(self, t: float, relative_speed_m_s: float) -> int | None:
        """At time ``t`` (s): the sequence number to send now, or None if not due yet."""
        if t + 1e-12 < self.next_time:
            return None
        seq = self.seq
        self.seq = (self.seq + 1) % 2**32
        self.next_time = t + beacon_interval(self.cfg, relative_speed_m_s)
        return seq


def make_beacon(
    fix: GnssFix, d_id: str, seq: int, origin: GeodeticOrigin, airframe: str,
    colour: tuple[int, int, int],
) -> Beacon:
    """The beacon a vehicle sends from its GNSS ``fix`` (ENU → WGS84 through ``origin``)."""
    lat, lon, h = (float(x) for x in origin.to_geodetic(fix.position))
    speed, course, climb = course_from_velocity(fix.velocity)
    return Beacon(
        d_id=d_id, seq=seq, t=fix.t, lat_deg=lat, lon_deg=lon, height_m=h, speed_m_s=speed,
        course_rad=course, vertical_speed_m_s=climb, airframe=airframe, colour=colour,
    )


def colour_to_rgb8(colour: tuple[float, ...] | list[float]) -> tuple[int, int, int]:
    """An airframe colour (RGB or RGBA floats in [0, 1], as URDF/PyBullet use) → sRGB 0–255."""
    c = list(colour)[:3]
    if len(c) != 3 or not all(isinstance(x, int | float) and 0 <= x <= 1 for x in c):
        raise ConfigError(f"colour {colour!r}: expected 3 or 4 numbers in [0, 1]")
    r, g, b = (round(255 * float(x)) for x in c)
    return (r, g, b)


def beacon_position_enu(b: Beacon, origin: GeodeticOrigin) -> np.ndarray:
    """(3,) ENU position (m) a receiver reads from beacon ``b``."""
    return origin.to_enu(b.geodetic())

