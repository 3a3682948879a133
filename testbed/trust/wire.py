"""Beacon record and its versioned binary wire format (Remote ID-like, ASTM F3411 field set).

Wire format, version 1: 46 bytes, big-endian (network order), no padding
(``struct`` format ``!BBH4sIQiiiHHhB3sI``):

======  =====  ==============  =============================================================
offset  bytes  field           encoding (resolution; range)
======  =====  ==============  =============================================================
0       1      version         uint8, = 1
1       1      flags           uint8; bit 0 = SIGNED (reserved: a later version appends a
                               signature block before the checksum — v1 rejects it); bits 1–7
                               reserved, must be 0
2       2      length          uint16, total packet length in bytes including the checksum
                               (46 in v1; lets a later signed variant grow the packet)
4       4      d_id            IPv4 address of the sender (its digital identity)
8       4      seq             uint32 sequence number (wraps modulo 2³²)
12      8      timestamp       uint64, µs of simulation time, ≤ 2⁵³ (±0.5 µs quantisation)
20      4      latitude        int32, 1e-7 deg (F3411); |lat| ≤ 90°; ±5.6 mm quantisation
24      4      longitude       int32, 1e-7 deg (F3411); |lon| ≤ 180°; ±5.6 mm·cos(lat)
28      4      height          int32, mm above the WGS84 ellipsoid (F3411 has 0.5 m; finer here
                               because the paper ranges at 8–10 m); ±0.5 mm
32      2      speed           uint16, 0.01 m/s horizontal ground speed (F3411: 0.25 m/s);
                               0–655.35 m/s; ±5 mm/s
34      2      course          uint16, 0.01 deg clockwise from true north (F3411 direction);
                               [0, 36000); ±0.005°
36      2      vertical_speed  int16, 0.01 m/s, up positive (F3411: 0.5 m/s); ±327.67 m/s
38      1      airframe        uint8 code: 1 quadrotor, 2 hexacopter, 3 octocopter, 4 other
                               multirotor (the kinds of ``testbed.sim.airframe.KINDS``; F3411 UA
                               type 2 covers all as "helicopter or multirotor", we need the
                               finer split); other codes are rejected
39      3      colour          3 × uint8 sRGB of the airframe's dominant colour
42      4      checksum        uint32 CRC-32 (zlib.crc32, IEEE 802.3) of bytes 0–41
======  =====  ==============  =============================================================

:func:`encode` quantises to this grid (round half to even); :func:`decode` returns values on the
grid, so ``encode(decode(p)) == p`` for every valid packet ``p``. Any malformed input raises
:class:`BeaconFormatError` (a ``ValueError``) whose :attr:`~BeaconFormatError.field` names the
offending field; no other exception escapes :func:`decode`.

Wire format, version 2 (signed; :func:`encode_signed` / :func:`decode_signed`, keys and
verification in :mod:`testbed.trust.auth`): bytes 0–41 are the version-1 body with version = 2,
flags = 0x01 (SIGNED, required) and length = 49 + tag length; then

======  =====  ==============  =============================================================
offset  bytes  field           encoding
======  =====  ==============  =============================================================
0–41    42     body            as version 1 (version = 2, flags = 0x01, length = total)
42      1      scheme          uint8: 1 = Ed25519 (RFC 8032), 2 = HMAC-SHA256 truncated to
                               128 bits (RFC 2104, truncation as RFC 4868); others rejected
43      1      key_id          uint8 key epoch of the signer (key rotation; the keyring says
                               which epoch is current for each D-ID)
44      1      tag_length      uint8, = 64 for Ed25519, = 16 for HMAC-SHA256-128
45      L      tag             signature / MAC over bytes 0–44 (prefixed by a domain string,
                               see :mod:`testbed.trust.auth`); L = tag_length
45+L    4      checksum        uint32 CRC-32 of bytes 0 … 44+L (channel errors, not security)
======  =====  ==============  =============================================================

Total 113 bytes with Ed25519, 65 bytes with HMAC-SHA256-128. The version-1 :func:`decode` keeps
rejecting version 2 (field ``version``) and a version-1 packet with the SIGNED flag (``flags``).
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import operator
import struct
import zlib

import numpy as np

from testbed.errors import TestbedError

VERSION = 1
SIGNED_VERSION = 2
FLAG_SIGNED = 0x01
_LAYOUT = struct.Struct("!BBH4sIQiiiHHhB3sI")
PACKET_SIZE = _LAYOUT.size  # 46 bytes
_BODY = struct.Struct("!BBH4sIQiiiHHhB3s")
BODY_SIZE = _BODY.size  # 42 bytes
_AUTH_HEADER = struct.Struct("!BBB")  # scheme, key_id, tag_length
SIGNED_PREFIX_SIZE = BODY_SIZE + _AUTH_HEADER.size  # 45 bytes: what the tag authenticates
#: signature scheme name → wire code (offset 42 of a version-2 packet)
SCHEME_CODES: dict[str, int] = {"ed25519": 1, "hmac-sha256-128": 2}
#: signature scheme name → tag length in bytes
TAG_SIZES: dict[str, int] = {"ed25519": 64, "hmac-sha256-128": 16}
_SCHEME_NAMES = {v: k for k, v in SCHEME_CODES.items()}

AIRFRAME_CODES: dict[str, int] = {"quadrotor": 1, "hexacopter": 2, "octocopter": 3, "multirotor": 4}
_AIRFRAME_NAMES = {v: k for k, v in AIRFRAME_CODES.items()}

LAT_SCALE = 1e7  # counts per degree
HEIGHT_SCALE = 1e3  # counts per metre
SPEED_SCALE = 100.0  # counts per m/s
COURSE_SCALE = 100.0  # counts per degree
TIME_SCALE = 1e6  # counts per second
MAX_TIMESTAMP_US = 2**53  # larger counts would not survive the float round trip (≈ 285 years)


class BeaconFormatError(TestbedError):
    """A beacon packet or field is malformed; :attr:`field` names the offending field."""

    def __init__(self, field: str, problem: str):
        self.field = field
        super().__init__(f"beacon {field}: {problem}")


@dataclasses.dataclass(frozen=True)
class Beacon:
    """What a vehicle broadcasts about itself (the AD P-ID with its D-ID).

    Units: ``t`` s of simulation time; latitude/longitude in degrees (WGS84), ``height_m`` m
    above the ellipsoid; ``speed_m_s`` horizontal ground speed; ``course_rad`` track angle
    clockwise from true north in [0, 2π); ``vertical_speed_m_s`` up positive; ``colour`` sRGB
    0–255.
    """

    d_id: str
    seq: int
    t: float
    lat_deg: float
    lon_deg: float
    height_m: float
    speed_m_s: float
    course_rad: float
    vertical_speed_m_s: float
    airframe: str
    colour: tuple[int, int, int]

    def velocity_enu(self) -> np.ndarray:
        """(3,) velocity in ENU (m/s) from speed, course (clockwise from north) and climb."""
        return np.array([
            self.speed_m_s * math.sin(self.course_rad),
            self.speed_m_s * math.cos(self.course_rad),
            self.vertical_speed_m_s,
        ])

    def geodetic(self) -> np.ndarray:
        """(3,) latitude°, longitude°, height m."""
        return np.array([self.lat_deg, self.lon_deg, self.height_m])


def course_from_velocity(velocity_enu: np.ndarray) -> tuple[float, float, float]:
    """ENU velocity (3,) m/s → (horizontal speed m/s, course rad clockwise from north in
    [0, 2π), vertical speed m/s). A zero horizontal velocity gives course 0."""
    ve, vn, vu = (float(x) for x in velocity_enu)
    return math.hypot(ve, vn), math.atan2(ve, vn) % (2 * math.pi), vu


def _finite(value: object, field: str) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        x = math.nan
    if not math.isfinite(x):
        raise BeaconFormatError(field, f"must be a finite number, got {value!r}")
    return x


def _quantise(value: float, scale: float, lo: int, hi: int, field: str) -> int:
    x = _finite(value, field) * scale
    if not math.isfinite(x):  # e.g. 1.8e301 deg × 1e7 overflows (found by fuzzing)
        raise BeaconFormatError(field, f"{value!r} is outside [{lo / scale}, {hi / scale}]")
    k = round(x)
    if not lo <= k <= hi:
        raise BeaconFormatError(field, f"{value!r} is outside [{lo / scale}, {hi / scale}]")
    return int(k)


def encode(b: Beacon) -> bytes:
    """Serialise ``b`` to a version-1 packet (46 bytes). Out-of-range fields raise
    :class:`BeaconFormatError` naming the field."""
    body = _pack_body(b, VERSION, 0, PACKET_SIZE)
    return body + struct.pack("!I", zlib.crc32(body))


def _pack_body(b: Beacon, version: int, flags: int, length: int) -> bytes:
    """Bytes 0–41 (the version-1 body layout) with the given header values."""
    try:
        if not isinstance(b.d_id, str):  # IPv4Address would take an int and rename the sender
            raise TypeError
        ip = ipaddress.IPv4Address(b.d_id).packed
    except (ipaddress.AddressValueError, ValueError, TypeError):
        raise BeaconFormatError("d_id", f"{b.d_id!r} is not an IPv4 address") from None
    try:
        seq = operator.index(b.seq)
    except TypeError:
        raise BeaconFormatError("seq", f"{b.seq!r} is not an integer") from None
    if not 0 <= seq < 2**32:
        raise BeaconFormatError("seq", f"{b.seq!r} is outside [0, 2^32)")
    ts = _quantise(b.t, TIME_SCALE, 0, MAX_TIMESTAMP_US, "timestamp")
    lat = _quantise(b.lat_deg, LAT_SCALE, -900_000_000, 900_000_000, "latitude")
    lon = _quantise(b.lon_deg, LAT_SCALE, -1_800_000_000, 1_800_000_000, "longitude")
    height = _quantise(b.height_m, HEIGHT_SCALE, -(2**31), 2**31 - 1, "height")
    speed = _quantise(b.speed_m_s, SPEED_SCALE, 0, 2**16 - 1, "speed")
    course = round(math.degrees(_finite(b.course_rad, "course")) * COURSE_SCALE) % 36_000
    vs = _quantise(b.vertical_speed_m_s, SPEED_SCALE, -(2**15), 2**15 - 1, "vertical_speed")
    if b.airframe not in AIRFRAME_CODES:
        raise BeaconFormatError(
            "airframe", f"unknown type {b.airframe!r} (known: {', '.join(AIRFRAME_CODES)})"
        )
    colour = tuple(b.colour)
    if len(colour) != 3 or not all(isinstance(c, int) and 0 <= c <= 255 for c in colour):
        raise BeaconFormatError("colour", f"{b.colour!r} is not three integers in 0–255")
    return _BODY.pack(
        version, flags, length, ip, seq, ts, lat, lon, height, speed, course, vs,
        AIRFRAME_CODES[b.airframe], bytes(colour),
    )


def _header(data: bytes) -> tuple[bytes, int, int, int]:
    """``(bytes(data), version, flags, length field)``; checks the type and the 4-byte minimum."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise BeaconFormatError("data", f"expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < 4:
        raise BeaconFormatError("length", f"{len(data)} bytes is shorter than the 4-byte header")
    version, flags, length = struct.unpack_from("!BBH", data)
    return data, version, flags, length


def decode(data: bytes) -> Beacon:
    """Parse a version-1 packet. Malformed input raises :class:`BeaconFormatError`, checked in
    this order: type, length, version, flags, length field, checksum, field ranges."""
    data, version, flags, length = _header(data)
    if version != VERSION:
        raise BeaconFormatError("version", f"unsupported version {version} (this decoder: 1)")
    if flags & FLAG_SIGNED:
        raise BeaconFormatError("flags", "signed beacons are not supported by version 1")
    if flags:
        raise BeaconFormatError("flags", f"reserved bits set (0x{flags:02x})")
    if length != PACKET_SIZE:
        raise BeaconFormatError("length", f"length field {length}, version 1 is {PACKET_SIZE}")
    if len(data) != length:
        raise BeaconFormatError("length", f"{len(data)} bytes, length field says {length}")
    if zlib.crc32(data[:-4]) != struct.unpack_from("!I", data, len(data) - 4)[0]:
        raise BeaconFormatError("checksum", "CRC-32 mismatch")
    return _unpack_body(data)


def _unpack_body(data: bytes) -> Beacon:
    """The beacon in bytes 0–41 (header already checked), with the field-range checks."""
    (_, _, _, ip, seq, ts, lat, lon, height, speed, course, vs, airframe, colour) = (
        _BODY.unpack_from(data)
    )
    if ts > MAX_TIMESTAMP_US:
        raise BeaconFormatError("timestamp", f"{ts} µs exceeds the maximum 2^53 µs")
    if not -900_000_000 <= lat <= 900_000_000:
        raise BeaconFormatError("latitude", f"{lat / LAT_SCALE}° is outside [-90, 90]")
    if not -1_800_000_000 <= lon <= 1_800_000_000:
        raise BeaconFormatError("longitude", f"{lon / LAT_SCALE}° is outside [-180, 180]")
    if course >= 36_000:
        raise BeaconFormatError("course", f"{course / COURSE_SCALE}° is outside [0, 360)")
    if airframe not in _AIRFRAME_NAMES:
        raise BeaconFormatError("airframe", f"unknown airframe code {airframe}")
    return Beacon(
        d_id=str(ipaddress.IPv4Address(ip)),
        seq=seq,
        t=ts / TIME_SCALE,
        lat_deg=lat / LAT_SCALE,
        lon_deg=lon / LAT_SCALE,
        height_m=height / HEIGHT_SCALE,
        speed_m_s=speed / SPEED_SCALE,
        course_rad=math.radians(course / COURSE_SCALE),
        vertical_speed_m_s=vs / SPEED_SCALE,
        airframe=_AIRFRAME_NAMES[airframe],
        colour=(colour[0], colour[1], colour[2]),
    )


@dataclasses.dataclass(frozen=True)
class SignedBeacon:
    """A parsed version-2 packet: the ``beacon``, the signature ``scheme`` name, the signer's
    ``key_id``, ``signed_bytes`` (bytes 0–44, the message the tag covers) and the ``tag``."""

    beacon: Beacon
    scheme: str
    key_id: int
    signed_bytes: bytes
    tag: bytes


def signed_prefix(b: Beacon, scheme: str, key_id: int) -> bytes:
    """Bytes 0–44 of the version-2 packet for ``b`` (the part the tag authenticates).

    ``scheme``: a key of :data:`SCHEME_CODES`; ``key_id``: 0–255. Bad values raise
    :class:`BeaconFormatError` naming the field."""
    if scheme not in SCHEME_CODES:
        raise BeaconFormatError("scheme", f"unknown scheme {scheme!r} (known: "
                                          f"{', '.join(SCHEME_CODES)})")
    if not (isinstance(key_id, int) and 0 <= key_id <= 255):
        raise BeaconFormatError("key_id", f"{key_id!r} is not an integer in 0–255")
    tag_len = TAG_SIZES[scheme]
    body = _pack_body(b, SIGNED_VERSION, FLAG_SIGNED, SIGNED_PREFIX_SIZE + tag_len + 4)
    return body + _AUTH_HEADER.pack(SCHEME_CODES[scheme], key_id, tag_len)


def encode_signed(prefix: bytes, tag: bytes) -> bytes:
    """The full version-2 packet: ``prefix`` from :func:`signed_prefix`, the ``tag`` computed
    over it, and the CRC-32. A tag of the wrong length raises :class:`BeaconFormatError`."""
    if len(prefix) != SIGNED_PREFIX_SIZE:
        raise BeaconFormatError("length", f"prefix of {len(prefix)} bytes, expected "
                                          f"{SIGNED_PREFIX_SIZE}")
    if len(tag) != prefix[-1]:
        raise BeaconFormatError("tag_length", f"tag of {len(tag)} bytes, header says "
                                              f"{prefix[-1]}")
    head = bytes(prefix) + bytes(tag)
    return head + struct.pack("!I", zlib.crc32(head))


def decode_signed(data: bytes) -> SignedBeacon:
    """Parse a version-2 packet (does *not* verify the tag: :mod:`testbed.trust.auth` does).

    Malformed input raises :class:`BeaconFormatError`, checked in this order: type, length,
    version, flags, length field, checksum, scheme, tag length, field ranges."""
    data, version, flags, length = _header(data)
    if version != SIGNED_VERSION:
        raise BeaconFormatError("version", f"version {version} is not the signed version 2")
    if flags != FLAG_SIGNED:
        raise BeaconFormatError("flags", f"version 2 needs flags 0x01 (SIGNED), got "
                                         f"0x{flags:02x}")
    if len(data) != length:
        raise BeaconFormatError("length", f"{len(data)} bytes, length field says {length}")
    if length < SIGNED_PREFIX_SIZE + 4:
        raise BeaconFormatError("length", f"{length} bytes is shorter than the "
                                          f"{SIGNED_PREFIX_SIZE + 4}-byte minimum")
    if zlib.crc32(data[:-4]) != struct.unpack_from("!I", data, length - 4)[0]:
        raise BeaconFormatError("checksum", "CRC-32 mismatch")
    code, key_id, tag_len = _AUTH_HEADER.unpack_from(data, BODY_SIZE)
    if code not in _SCHEME_NAMES:
        raise BeaconFormatError("scheme", f"unknown scheme code {code}")
    scheme = _SCHEME_NAMES[code]
    if tag_len != TAG_SIZES[scheme] or length != SIGNED_PREFIX_SIZE + tag_len + 4:
        raise BeaconFormatError("tag_length", f"{tag_len} bytes in a {length}-byte packet; "
                                              f"{scheme} needs {TAG_SIZES[scheme]}")
    return SignedBeacon(_unpack_body(data), scheme, key_id, data[:SIGNED_PREFIX_SIZE],
                        data[SIGNED_PREFIX_SIZE:-4])
