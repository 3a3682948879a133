"""Geodetic origin of the world and ENU ⇄ WGS84 conversion (through pymap3d, never by hand)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pymap3d

from testbed.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class GeodeticOrigin:
    """WGS84 point at the world's ENU origin: latitude/longitude in degrees, height in metres.

    Default: an assumption — an open field near Beijing (the paper's authors are at BUPT); the
    value only fixes where latitude/longitude beacons point, not any result.
    """

    lat_deg: float = 40.0
    lon_deg: float = 116.35
    height_m: float = 50.0

    def __post_init__(self) -> None:
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ConfigError(f"origin.lat_deg: {self.lat_deg} is outside [-90, 90]")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ConfigError(f"origin.lon_deg: {self.lon_deg} is outside [-180, 180]")

    def to_geodetic(self, enu: np.ndarray) -> np.ndarray:
        """ENU points (..., 3) in metres → (..., 3) of (lat°, lon°, height m)."""
        enu = np.asarray(enu, dtype=float)
        lat, lon, h = pymap3d.enu2geodetic(
            enu[..., 0], enu[..., 1], enu[..., 2], self.lat_deg, self.lon_deg, self.height_m
        )
        return np.stack([lat, lon, h], axis=-1)

    def to_enu(self, geodetic: np.ndarray) -> np.ndarray:
        """(..., 3) of (lat°, lon°, height m) → ENU points (..., 3) in metres."""
        g = np.asarray(geodetic, dtype=float)
        e, n, u = pymap3d.geodetic2enu(
            g[..., 0], g[..., 1], g[..., 2], self.lat_deg, self.lon_deg, self.height_m
        )
        return np.stack([e, n, u], axis=-1)
