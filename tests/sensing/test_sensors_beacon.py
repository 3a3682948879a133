"""Beacon wire format (property-based), geodetic round trip, adaptive interval and scheduler."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.errors import ConfigError
from testbed.io.geodesy import GeodeticOrigin
from testbed.sensing.beacon import (
    BeaconIntervalConfig,
    BeaconScheduler,
    beacon_interval,
    beacon_position_enu,
    colour_to_rgb8,
    make_beacon,
    neighbourhood_relative_speed,
)
from testbed.sensing.gnss import GnssFix
from testbed.trust.wire import (
    AIRFRAME_CODES,
    PACKET_SIZE,
    Beacon,
    BeaconFormatError,
    course_from_velocity,
    decode,
    encode,
)

# Beacons whose every field lies on the wire's quantisation grid.
grid_beacons = st.builds(
    Beacon,
    d_id=st.integers(0, 2**32 - 1).map(lambda k: f"{k >> 24}.{(k >> 16) & 255}.{(k >> 8) & 255}."
                                                 f"{k & 255}"),
    seq=st.integers(0, 2**32 - 1),
    t=st.integers(0, 2**53).map(lambda k: k / 1e6),
    lat_deg=st.integers(-900_000_000, 900_000_000).map(lambda k: k / 1e7),
    lon_deg=st.integers(-1_800_000_000, 1_800_000_000).map(lambda k: k / 1e7),
    height_m=st.integers(-(2**31), 2**31 - 1).map(lambda k: k / 1e3),
    speed_m_s=st.integers(0, 2**16 - 1).map(lambda k: k / 100),
    course_rad=st.integers(0, 35_999).map(lambda k: math.radians(k / 100)),
    vertical_speed_m_s=st.integers(-(2**15), 2**15 - 1).map(lambda k: k / 100),
    airframe=st.sampled_from(sorted(AIRFRAME_CODES)),
    colour=st.tuples(*[st.integers(0, 255)] * 3),
)


def _sample() -> Beacon:
    return Beacon("10.0.0.7", 42, 12.345678, 40.0001234, 116.3509876, 65.432, 3.21,
                  math.radians(271.5), -1.25, "hexacopter", (20, 20, 20))


def _with_crc(body: bytes) -> bytes:
    return body[:-4] + struct.pack("!I", zlib.crc32(body[:-4]))


@given(grid_beacons)
@settings(max_examples=300, deadline=None)
def test_round_trip_is_exact_on_the_grid(b):
    p = encode(b)
    assert len(p) == PACKET_SIZE == 46
    assert decode(p) == b
    assert encode(decode(p)) == p


@given(
    lat=st.floats(-90, 90), lon=st.floats(-180, 180), h=st.floats(-1000, 10_000),
    speed=st.floats(0, 600), course=st.floats(-10, 10), vs=st.floats(-300, 300),
    t=st.floats(0, 1e6),
)
@settings(max_examples=200, deadline=None)
def test_off_grid_values_decode_within_half_a_quantisation_step(lat, lon, h, speed, course, vs, t):
    b = Beacon("192.168.1.2", 1, t, lat, lon, h, speed, course, vs, "quadrotor", (0, 0, 0))
    d = decode(encode(b))
    assert abs(d.lat_deg - lat) <= 0.5e-7 + 1e-12
    assert abs(d.lon_deg - lon) <= 0.5e-7 + 1e-12
    assert abs(d.height_m - h) <= 0.5e-3 + 1e-9
    assert abs(d.speed_m_s - speed) <= 0.005 + 1e-9
    assert abs(d.vertical_speed_m_s - vs) <= 0.005 + 1e-9
    assert abs(d.t - t) <= 0.5e-6 + 1e-9
    dc = (d.course_rad - course + math.pi) % (2 * math.pi) - math.pi  # wrapped difference
    assert abs(dc) <= math.radians(0.005) + 1e-12


@given(st.binary(max_size=80))
@settings(max_examples=500, deadline=None)
def test_random_bytes_raise_only_the_typed_error(data):
    try:
        b = decode(data)
    except BeaconFormatError as exc:
        assert exc.field in {"length", "version", "flags", "checksum", "latitude", "longitude",
                             "course", "airframe", "timestamp"}
    else:  # astronomically unlikely, but then it must be a faithful packet
        assert encode(b) == data


@given(body=st.binary(min_size=PACKET_SIZE - 8, max_size=PACKET_SIZE - 8))
@settings(max_examples=500, deadline=None)
def test_well_framed_packets_with_random_fields_decode_or_name_the_field(body):
    # header valid and checksum correct: only the field-range checks can reject it
    data = _with_crc(struct.pack("!BBH", 1, 0, PACKET_SIZE) + body + b"\0\0\0\0")
    try:
        b = decode(data)
    except BeaconFormatError as exc:
        assert exc.field in {"latitude", "longitude", "course", "airframe", "timestamp"}
    else:
        assert encode(b) == data


@given(grid_beacons, st.integers(0, PACKET_SIZE - 1), st.binary(min_size=1, max_size=4))
@settings(max_examples=400, deadline=None)
def test_any_burst_of_up_to_four_corrupted_bytes_is_rejected(b, pos, noise):
    # CRC-32 detects every burst error of up to 32 bits; header bytes fail their own checks.
    p = bytearray(encode(b))
    for i, x in enumerate(noise):
        if pos + i < len(p):
            p[pos + i] ^= x or 0xFF
    with pytest.raises(BeaconFormatError):
        decode(bytes(p))


@given(grid_beacons, st.integers(-PACKET_SIZE, 20).filter(lambda n: n != 0))
@settings(max_examples=100, deadline=None)
def test_truncated_or_extended_packets_raise_length(b, delta):
    p = encode(b)
    q = p[:delta] if delta < 0 else p + bytes(delta)
    with pytest.raises(BeaconFormatError) as exc:
        decode(q)
    assert exc.value.field == "length"


@pytest.mark.parametrize("offset, value, field", [
    (0, 2, "version"), (1, 1, "flags"), (1, 4, "flags"), (38, 0, "airframe"), (38, 5, "airframe"),
])
def test_header_and_enum_errors_name_the_field(offset, value, field):
    p = bytearray(encode(_sample()))
    p[offset] = value
    with pytest.raises(BeaconFormatError, match=field) as exc:
        decode(_with_crc(bytes(p)))
    assert exc.value.field == field


@pytest.mark.parametrize("fmt, offset, value, field", [
    ("!i", 20, 900_000_001, "latitude"), ("!i", 24, -1_800_000_001, "longitude"),
    ("!H", 34, 36_000, "course"), ("!Q", 12, 2**53 + 1, "timestamp"),
])
def test_out_of_range_fields_name_the_field(fmt, offset, value, field):
    p = bytearray(encode(_sample()))
    struct.pack_into(fmt, p, offset, value)
    with pytest.raises(BeaconFormatError) as exc:
        decode(_with_crc(bytes(p)))
    assert exc.value.field == field


@pytest.mark.parametrize("change, field", [
    ({"d_id": "10.0.0.256"}, "d_id"), ({"seq": -1}, "seq"), ({"lat_deg": 91.0}, "latitude"),
    ({"speed_m_s": -0.1}, "speed"), ({"t": float("nan")}, "timestamp"),
    ({"airframe": "fixed_wing"}, "airframe"), ({"colour": (0, 0, 256)}, "colour"),
    ({"course_rad": float("inf")}, "course"),
])
def test_encode_rejects_bad_fields(change, field):
    import dataclasses

    with pytest.raises(BeaconFormatError) as exc:
        encode(dataclasses.replace(_sample(), **change))
    assert exc.value.field == field


def test_decode_rejects_non_bytes():
    with pytest.raises(BeaconFormatError, match="data"):
        decode("not bytes")  # type: ignore[arg-type]


@given(st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(-100, 3000))
@settings(max_examples=200, deadline=None)
def test_enu_geodetic_round_trip_below_a_millimetre(e, n, u):
    origin = GeodeticOrigin()
    enu = np.array([e, n, u])
    back = origin.to_enu(origin.to_geodetic(enu))
    assert np.linalg.norm(back - enu) < 1e-3


@pytest.mark.parametrize("lat, height", [(40.0, 50.0), (47.3, 410.0), (-33.9, 0.0), (75.0, 1e3)])
def test_enu_to_geodetic_agrees_with_the_textbook_radii_of_curvature(lat, height):
    """Independent of pymap3d (the round trip above uses it both ways, so a consistent east/north
    swap or sign error would pass it): 1 km north of the origin is Δφ = 1000 / (M + h), 1 km east
    Δλ = 1000 / ((N + h) cos φ), with the WGS84 meridian radius M = a(1−e²)/(1−e² sin²φ)^1.5 and
    prime-vertical radius N = a/√(1−e² sin²φ).

    Tolerances from the neglected second-order terms over d = 1 km: north, M changes along the
    arc (M'/M = 3e² sinφ cosφ / (1−e² sin²φ)), so using M at the origin errs by ½(M'/M)Δφ
    relative (≤ 8e-7 at these latitudes, 0.8 mm) plus (d/M)²/3 ≈ 8e-9: bound 2e-6. East, the
    tangent-plane point is exactly at atan(d / ((N+h) cos φ)), so the only term is
    (d / ((N+h) cos φ))²/3 (1.2e-7 at 75°): bound 3·that + 1e-9. Both are far below the 30 %
    a swap (M vs N cos φ) or any sign error would show."""
    a, f = 6378137.0, 1.0 / 298.257223563  # WGS84
    e2 = f * (2.0 - f)
    phi = math.radians(lat)
    w = 1.0 - e2 * math.sin(phi) ** 2
    m, n = a * (1.0 - e2) / w**1.5, a / math.sqrt(w)
    origin = GeodeticOrigin(lat_deg=lat, lon_deg=8.5, height_m=height)
    north, east = origin.to_geodetic(np.array([[0.0, 1000.0, 0.0], [1000.0, 0.0, 0.0]]))
    dphi = 1000.0 / (m + height)
    assert math.radians(north[0] - lat) == pytest.approx(dphi, rel=2e-6)
    assert north[1] == pytest.approx(8.5, abs=1e-12)  # due north keeps the longitude
    p = (n + height) * math.cos(phi)
    assert math.radians(east[1] - 8.5) == pytest.approx(1000.0 / p, rel=(1000.0 / p) ** 2 + 1e-9)
    assert east[0] < lat if lat > 0 else east[0] > lat  # a tangent-plane east step leaves the
    # parallel toward the equator (the parallel curves poleward)


def test_beacon_from_fix_carries_position_and_velocity_within_quantisation():
    origin = GeodeticOrigin()
    pos, vel = np.array([123.4, -56.7, 15.0]), np.array([-2.0, 1.5, 2.5])
    fix = GnssFix("m300", 3.5, pos, vel, np.zeros(3))
    b = decode(encode(make_beacon(fix, "10.0.0.1", 7, origin, "quadrotor", (30, 30, 30))))
    # quantisation: ±0.5e-7° latitude ≈ 5.6 mm north, longitude ≈ 4.3 mm east at 40°, 0.5 mm up
    err = beacon_position_enu(b, origin) - pos
    assert abs(err[0]) < 4.4e-3 and abs(err[1]) < 5.7e-3 and abs(err[2]) < 0.6e-3
    # speed/climb ±5 mm/s, course ±0.005°: velocity error below 1 cm/s
    assert np.linalg.norm(b.velocity_enu() - vel) < 0.01
    speed, course, climb = course_from_velocity(np.array([0.0, -3.0, 0.0]))
    assert (speed, course, climb) == (3.0, pytest.approx(math.pi), 0.0)  # due south = 180°


def test_interval_rule_and_bounds():
    cfg = BeaconIntervalConfig()
    assert beacon_interval(cfg, 0.0) == 1.0
    assert beacon_interval(cfg, 2.0) == 1.0  # 4 m / 2 m/s = 2 s, clipped to T_max
    assert beacon_interval(cfg, 10.0) == pytest.approx(0.4)
    assert beacon_interval(cfg, 100.0) == 0.1  # clipped to T_min
    assert neighbourhood_relative_speed(np.zeros(3), np.empty((0, 3))) == 0.0
    v = neighbourhood_relative_speed(np.array([1.0, 0, 0]), np.array([[1.0, 3, 0], [4, 4, 0]]))
    assert v == pytest.approx(5.0)
    with pytest.raises(ConfigError, match="min_interval_s"):
        BeaconIntervalConfig(min_interval_s=2.0)


def test_scheduler_rate_follows_the_interval():
    sch = BeaconScheduler(BeaconIntervalConfig(), np.random.default_rng(0))
    assert 0 <= sch.next_time < 1.0
    dt, sent = 1 / 240, []
    for k in range(240 * 100):  # 100 s at 10 m/s relative speed → one beacon per 0.4 s
        seq = sch.poll(k * dt, 10.0)
        if seq is not None:
            sent.append((k * dt, seq))
    gaps = np.diff([t for t, _ in sent])
    assert [s for _, s in sent] == list(range(len(sent)))
    assert np.all((gaps >= 0.4 - 1e-9) & (gaps < 0.4 + dt + 1e-9))  # next physics step after due


def test_airframe_codes_cover_every_airframe_kind():
    from testbed.sim.airframe import KINDS

    assert set(AIRFRAME_CODES) == set(KINDS)


def test_colour_conversion():
    assert colour_to_rgb8((0.1, 0.1, 0.1, 1.0)) == (26, 26, 26)
    with pytest.raises(ConfigError):
        colour_to_rgb8((2.0, 0, 0))
