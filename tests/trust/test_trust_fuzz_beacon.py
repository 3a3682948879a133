"""Fuzzing the beacon decoders and the verifier: nothing but the typed error or a counted
rejection, whatever arrives over the air.

``DPI_FUZZ=long`` runs 10 000 examples per test (profiles in ``tests/conftest.py``).
"""

from __future__ import annotations

import math
import os
import struct
import zlib

import pytest
from fuzz.mutations import mutate, operations
from hypothesis import example, given, settings
from hypothesis import strategies as st

from testbed.trust.auth import VERDICTS, BeaconSigner, BeaconVerifier, generate_keyring
from testbed.trust.wire import Beacon, BeaconFormatError, decode, decode_signed, encode

FUZZ = settings.get_profile("dpi-fuzz-" + os.environ.get("DPI_FUZZ", "short"))

IDS = ["10.0.0.1", "10.0.0.2"]
RINGS = {s: generate_keyring(IDS, s, seed=21) for s in ("ed25519", "hmac-sha256-128")}
T = 100.0


def _beacon(seq: int) -> Beacon:
    return Beacon("10.0.0.1", seq, T, 40.0001234, 116.3509876, 65.432, 3.21, 4.7, -1.25,
                  "hexacopter", (20, 20, 20))


# valid packets: v1, and v2 under both schemes
ORIGINALS = [encode(_beacon(5))] + [BeaconSigner(r, "10.0.0.1").sign(_beacon(5))
                                    for r in RINGS.values()]


def _fresh_verifiers() -> list[BeaconVerifier]:
    return [BeaconVerifier(r.public()) for r in RINGS.values()]


def _check_everything(packet: bytes) -> list[str]:
    """Run both decoders and both verifiers on ``packet``; only the typed error may escape the
    decoders, nothing may escape the verifiers; return the verdict kinds."""
    for dec in (decode, decode_signed):
        try:
            b = dec(packet)
        except BeaconFormatError:
            continue
        if dec is decode:  # on the grid: the round trip is exact
            assert isinstance(b, Beacon) and encode(b) == packet
    kinds = []
    for v in _fresh_verifiers():
        verdict = v.verify(packet, T)
        assert verdict.kind in VERDICTS
        assert (verdict.beacon is not None) == verdict.accepted
        assert v.counters.as_dict()[verdict.kind] == 1 and sum(v.counters.as_dict().values()) == 1
        kinds.append(verdict.kind)
    return kinds


@FUZZ
@given(st.binary(max_size=300))
def test_random_bytes_are_refused_with_the_typed_error(data):
    kinds = _check_everything(data)
    assert "accepted" not in kinds  # a random string passing CRC and signature: ≤ 2⁻³² · 2⁻¹²⁸


def _recrc(p: bytes) -> bytes:
    return p[:-4] + struct.pack("!I", zlib.crc32(p[:-4])) if len(p) >= 4 else p


@FUZZ
@given(which=st.integers(0, len(ORIGINALS) - 1),
       ops=operations(("flip", "set", "insert", "delete", "truncate", "extend"), 4, 80),
       repair_crc=st.booleans())
def test_mutated_packets_are_refused_unless_unchanged(which, ops, repair_crc):
    # repair_crc models an attacker who edits a packet and fixes its checksum: then only the
    # signature stands between the edit and the receiver
    original = ORIGINALS[which]
    p = mutate(original, ops)
    if repair_crc:
        p = _recrc(p)
    kinds = _check_everything(p)
    if p != original:
        assert "accepted" not in kinds


@FUZZ
@given(scheme=st.sampled_from(sorted(RINGS)), pos=st.integers(0, 112), bit=st.integers(0, 7))
def test_every_single_bit_flip_of_a_signed_packet_is_rejected(scheme, pos, bit):
    p = BeaconSigner(RINGS[scheme], "10.0.0.1").sign(_beacon(9))
    pos %= len(p) - 4
    flipped = bytearray(p)
    flipped[pos] ^= 1 << bit
    for q in (bytes(flipped), _recrc(bytes(flipped))):
        v = BeaconVerifier(RINGS[scheme].public())
        verdict = v.verify(q, T)
        assert not verdict.accepted
        assert v.counters.rejected == 1


finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.integers(-(2**70), 2**70), st.text(max_size=5), st.none())


@pytest.mark.slow
@FUZZ
@given(d_id=st.one_of(st.just("10.0.0.1"), st.text(max_size=20), st.integers()),
       seq=st.one_of(st.integers(-5, 2**33), st.floats(), st.text(max_size=3)),
       t=finite_or_not, lat=finite_or_not, lon=finite_or_not, h=finite_or_not,
       speed=finite_or_not, course=finite_or_not, vs=finite_or_not,
       airframe=st.one_of(st.sampled_from(["quadrotor", "hexacopter", "rotor"]), st.text()),
       colour=st.one_of(st.tuples(*[st.integers(-2, 300)] * 3),
                        st.lists(st.integers(0, 255), max_size=4).map(tuple)))
@example(d_id="10.0.0.1", seq=0, t=0.0, lat=0.0, lon=1.7976931348623158e301, h=0.0, speed=0.0,
         course=0.0, vs=0.0, airframe="quadrotor", colour=(0, 0, 0))  # was OverflowError
def test_encoders_refuse_bad_fields_with_the_typed_error(d_id, seq, t, lat, lon, h, speed,
                                                          course, vs, airframe, colour):
    b = Beacon(d_id, seq, t, lat, lon, h, speed, course, vs, airframe, colour)
    signer = BeaconSigner(RINGS["hmac-sha256-128"], "10.0.0.1")
    try:
        p = encode(b)
    except BeaconFormatError:
        p = None
    try:
        s = signer.sign(b)
    except BeaconFormatError:
        s = None
    assert (p is None) == (s is None) or d_id != "10.0.0.1"
    if p is not None:  # what was encoded decodes to the grid, within half a step of the input
        got = decode(p)
        assert got.d_id == d_id and got.seq == seq
        assert math.isclose(got.lat_deg, float(lat), abs_tol=0.5e-7 + 1e-12)
        assert math.isclose(got.height_m, float(h), abs_tol=0.5e-3 + 1e-9)
    if s is not None:
        assert decode_signed(s).beacon == decode(p)
