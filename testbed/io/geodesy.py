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


# Farthest a recorded sample may lie from the world's origin. The world is the flat ENU tangent
# plane at the origin; the Earth's surface falls away below it by about d²/2R (R ≈ 6371 km), which
# is about 200 m at 50 km — beyond that a flat local world misrepresents heights and distances.
MAX_ORIGIN_DISTANCE_M = 50_000.0


def parse_origin(text: str) -> GeodeticOrigin:
    """``"LAT,LON[,ALT]"`` (degrees, degrees, metres; ALT defaults to 0) → :class:`GeodeticOrigin`.

    ALT is a height in the datum of the logs placed through it. Raises
    :class:`~testbed.errors.ConfigError` naming the text for a malformed or out-of-range value.
    """
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (2, 3):
        raise ConfigError(f"--origin {text!r}: expected LAT,LON or LAT,LON,ALT")
    values = []
    for name, part in zip(("LAT", "LON", "ALT")[: len(parts)], parts, strict=True):
        try:
            v = float(part)
        except ValueError:
            raise ConfigError(f"--origin {text!r}: {name} is not a number: {part!r}") from None
        if not np.isfinite(v):
            raise ConfigError(f"--origin {text!r}: {name} is not finite: {part!r}")
        values.append(v)
    lat, lon = values[0], values[1]
    if not -90.0 <= lat <= 90.0:
        raise ConfigError(f"--origin {text!r}: LAT {lat} is outside [-90, 90]")
    if not -180.0 <= lon <= 180.0:
        raise ConfigError(f"--origin {text!r}: LON {lon} is outside [-180, 180]")
    return GeodeticOrigin(lat, lon, values[2] if len(values) == 3 else 0.0)
