"""Turn the testbed's raw observations into the pipeline's typed inputs (the wiring layer).

- :func:`observer_state` — the observer's own state from its GNSS fix (the M300 flies RTK) and its
  heading (IMU/compass; taken from the attitude, its error is not modelled).
- :func:`beacon_adpid` — a received beacon → AD P-ID: ENU position read through the geodetic
  origin, velocity from speed/course/climb, a position covariance from the sender's GNSS error
  model (the wire format carries no accuracy field, so the receiver assumes the standalone model's
  stationary σ per axis — an assumption), airframe and a colour name, and the RSSI range.
- :func:`radar_vdpids` — radar detections → polar VD P-IDs with the radar's configured σ.
- :func:`colour_name` — sRGB → a coarse colour name, the vocabulary shared by the beacon's colour
  field and the camera's colour estimate.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from pipeline.pids import ADPID, VDPID, ObserverState, PolarMeasurement
from testbed.io.geodesy import GeodeticOrigin
from testbed.sensing.beacon import beacon_position_enu
from testbed.sensing.gnss import GnssErrorModel, GnssFix
from testbed.sensing.radar import RadarConfig, RadarDetection
from testbed.sensing.rssi_ranging import RssiFit
from testbed.sensing.suite import BeaconReception

#: Named colours (sRGB 0-255) for the categorical colour feature; an assumption: coarse bins a
#: camera can tell apart under varying light.
PALETTE: dict[str, tuple[int, int, int]] = {
    "black": (25, 25, 25), "grey": (128, 128, 128), "white": (235, 235, 235),
    "red": (200, 40, 40), "orange": (230, 130, 30), "yellow": (230, 210, 40),
    "green": (50, 160, 60), "blue": (40, 80, 200),
}


def colour_name(rgb: Sequence[float]) -> str:
    """Nearest :data:`PALETTE` name to an sRGB colour (0-255), by Euclidean distance."""
    c = np.asarray(rgb, dtype=float).reshape(3)
    names = list(PALETTE)
    d = [float(np.sum((c - np.asarray(PALETTE[n])) ** 2)) for n in names]
    return names[int(np.argmin(d))]


def gnss_position_cov(model: GnssErrorModel) -> np.ndarray:
    """(3, 3) stationary GNSS position covariance (bias + white noise, per axis), m²."""
    return np.diag(model.bias_sigma**2 + model.white_sigma**2)


def gnss_velocity_cov(model: GnssErrorModel) -> np.ndarray:
    """(3, 3) GNSS velocity covariance, (m/s)²."""
    return np.diag(model.velocity_sigma**2)


def observer_state(fix: GnssFix, heading: float, own_gnss: GnssErrorModel | None = None
                   ) -> ObserverState:
    """The observer's own state at the fix time from its GNSS fix (error model ``own_gnss``; None:
    known exactly) and heading (rad, CCW from east)."""
    if own_gnss is None:
        return ObserverState(t=fix.t, position=fix.position, velocity=fix.velocity,
                             heading=heading)
    return ObserverState(t=fix.t, position=fix.position, velocity=fix.velocity, heading=heading,
                         position_cov=gnss_position_cov(own_gnss),
                         bias_sigma=own_gnss.bias_sigma, white_sigma=own_gnss.white_sigma)


def beacon_adpid(rx: BeaconReception, origin: GeodeticOrigin, sender_gnss: GnssErrorModel,
                 rssi_fit: RssiFit | None = None) -> ADPID:
    """AD P-ID of a received beacon (world ENU; time = the beacon's own fix time)."""
    b = rx.beacon
    rssi_range = sigma = None
    if rssi_fit is not None:
        rssi_range = float(rssi_fit.range_m(rx.rssi_dbm))
        sigma = float(rssi_range * rssi_fit.sigma_ln)
    # the wire carries the fix time in whole µs: a beacon sent and received in one epoch can read
    # up to 0.5 µs after its reception; it cannot be from the future, so clamp to the reception
    t_fix = min(float(b.t), float(rx.t))
    return ADPID(
        d_id=b.d_id, t=t_fix, position=beacon_position_enu(b, origin),
        position_cov=gnss_position_cov(sender_gnss), velocity=b.velocity_enu(),
        velocity_cov=gnss_velocity_cov(sender_gnss), airframe=b.airframe,
        colour=colour_name(b.colour), rssi_range=rssi_range, rssi_range_sigma=sigma,
        bias_sigma=sender_gnss.bias_sigma, white_sigma=sender_gnss.white_sigma)


def radar_vdpids(detections: Iterable[RadarDetection], config: RadarConfig) -> list[VDPID]:
    """Polar VD P-IDs (source ``"radar"``) with the radar's configured noise σ."""
    s_r = config.sigma_range_m
    s_t = np.radians(config.sigma_azimuth_deg)
    s_p = np.radians(config.sigma_elevation_deg)
    return [VDPID(t=d.t, polar=PolarMeasurement(d.range_m, d.azimuth_rad, d.elevation_rad,
                                                s_r, float(s_t), float(s_p)), source="radar")
            for d in detections]
