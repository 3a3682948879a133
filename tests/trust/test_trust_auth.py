"""Authenticated beacons: the signed wire layout, keyrings, and the receiver's verdicts.

Floors: every honest beacon of a real sensor-suite flight and of a lossy, reordered
stream is accepted; every forged, replayed and stale one is rejected and counted by kind.
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct
import tomllib
import zlib

import numpy as np
import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.cli import main
from testbed.errors import ConfigError
from testbed.sensing.suite import SensorsConfig, SensorSuite, VehicleSensors
from testbed.sim.state import VehicleState
from testbed.sim.trajectories.paper import paper_trial
from testbed.trust.auth import (
    DOMAIN,
    SCHEMES,
    AuthCounters,
    BeaconSigner,
    BeaconVerifier,
    FreshnessPolicy,
    KeyringError,
    TagCache,
    generate_keyring,
    keyring_from_mapping,
    load_keyring,
    write_keyring,
)
from testbed.trust.wire import (
    PACKET_SIZE,
    Beacon,
    BeaconFormatError,
    decode,
    decode_signed,
    encode,
    encode_signed,
    signed_prefix,
)

IDS = ["10.0.0.1", "10.0.0.2", "10.0.0.3"]


def _beacon(d_id: str = "10.0.0.1", seq: int = 7, t: float = 10.0) -> Beacon:
    return Beacon(d_id, seq, t, 40.0001234, 116.3509876, 65.432, 3.21, math.radians(271.5),
                  -1.25, "hexacopter", (20, 20, 20))


def _recrc(p: bytes) -> bytes:
    """What an attacker who edits a packet does: fix the CRC so that only the tag can object."""
    return p[:-4] + struct.pack("!I", zlib.crc32(p[:-4]))


# ----------------------------------------------------------------------------- wire layout


@pytest.mark.parametrize("scheme,tag_len", [("ed25519", 64), ("hmac-sha256-128", 16)])
def test_signed_layout_byte_by_byte(scheme, tag_len):
    ring = generate_keyring(IDS, scheme, seed=1, key_id=5)
    b = _beacon()
    p = BeaconSigner(ring, b.d_id).sign(b)
    v1 = encode(b)
    assert len(p) == 42 + 3 + tag_len + 4
    # header: version 2, SIGNED flag, total length; bytes 4–41 identical to the v1 body
    assert struct.unpack_from("!BBH", p) == (2, 0x01, len(p))
    assert p[4:42] == v1[4:42]
    assert p[42:45] == bytes([1 if scheme == "ed25519" else 2, 5, tag_len])
    assert struct.unpack("!I", p[-4:])[0] == zlib.crc32(p[:-4])
    sb = decode_signed(p)
    assert (sb.beacon, sb.scheme, sb.key_id, sb.signed_bytes, sb.tag) == (
        decode(v1), scheme, 5, p[:45], p[45:-4])
    # the v1 decoder still decodes v1 and rejects v2 by its version byte
    with pytest.raises(BeaconFormatError) as exc:
        decode(p)
    assert exc.value.field == "version"


def test_ed25519_tag_is_a_plain_rfc8032_signature_over_domain_and_prefix():
    # Independent check: verify with the library's raw API, and derive the public key of RFC
    # 8032 §7.1 test 1 through the keyring loader.
    sk = bytes.fromhex("9d61b19deffd5a60ba844af492ec2cc44449c5697b326919703bac031cae7f60")
    pk = bytes.fromhex("d75a980182b10ab7d54bfed3c964073a0ee172f3daa62325af021a68f707511a")
    ring = keyring_from_mapping({"format": 1, "scheme": "ed25519", "vehicle": [
        {"d_id": "10.0.0.1", "public_key": pk.hex(), "private_key": sk.hex()}]})
    p = BeaconSigner(ring, "10.0.0.1").sign(_beacon())
    Ed25519PrivateKey.from_private_bytes(sk).public_key().verify(p[45:-4], DOMAIN + p[:45])


def test_v1_packet_with_signed_flag_still_rejected_by_v1_decoder():
    p = bytearray(encode(_beacon()))
    p[1] = 0x01
    with pytest.raises(BeaconFormatError) as exc:
        decode(_recrc(bytes(p)))
    assert exc.value.field == "flags"


def test_signed_prefix_and_tag_checks():
    with pytest.raises(BeaconFormatError, match="scheme"):
        signed_prefix(_beacon(), "rsa", 0)
    with pytest.raises(BeaconFormatError, match="key_id"):
        signed_prefix(_beacon(), "ed25519", 256)
    prefix = signed_prefix(_beacon(), "ed25519", 0)
    with pytest.raises(BeaconFormatError, match="tag_length"):
        encode_signed(prefix, b"\0" * 16)


# ----------------------------------------------------------------------------- keyrings


@pytest.mark.parametrize("scheme", SCHEMES)
def test_keyring_file_round_trip_and_public_part(tmp_path, scheme):
    ring = generate_keyring(IDS, scheme, seed=4)
    path = write_keyring(tmp_path / "k.toml", ring)
    assert load_keyring(path) == ring
    assert os.stat(path).st_mode & 0o077 == 0  # secrets: owner only
    pub = ring.public()
    assert all(v.private_key is None for v in pub.vehicles.values())
    assert load_keyring(write_keyring(tmp_path / "p.toml", pub)) == pub
    # same seed, same keys; other seed or no seed, other keys
    assert generate_keyring(IDS, scheme, seed=4) == ring
    assert generate_keyring(IDS, scheme, seed=5) != ring
    assert generate_keyring(IDS, scheme) != generate_keyring(IDS, scheme)


def _doc(scheme: str = "ed25519") -> dict:
    return tomllib.loads(generate_keyring(IDS, scheme, seed=2).to_toml())


def _set(doc: dict, path: tuple, value) -> dict:
    node = doc
    for k in path[:-1]:
        node = node[k]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


_DELETE = object()
BAD_KEYRINGS = [
    ("ed25519", ("format",), 2, "format"),
    ("ed25519", ("scheme",), "rsa", "scheme"),
    ("ed25519", ("vehicle",), [], "vehicle"),
    ("ed25519", ("vehicle", 1, "d_id"), "10.0.0.256", "vehicle[1].d_id"),
    ("ed25519", ("vehicle", 1, "d_id"), "10.0.0.1", "vehicle[1] (10.0.0.1).d_id"),
    ("ed25519", ("vehicle", 2, "key_id"), 300, "vehicle[2] (10.0.0.3).key_id"),
    ("ed25519", ("vehicle", 0, "public_key"), "zz", "vehicle[0] (10.0.0.1).public_key"),
    ("ed25519", ("vehicle", 0, "public_key"), "00" * 31, "vehicle[0] (10.0.0.1).public_key"),
    ("ed25519", ("vehicle", 0, "public_key"), _DELETE, "vehicle[0] (10.0.0.1).public_key"),
    ("ed25519", ("vehicle", 2, "private_key"), "11" * 32, "vehicle[2] (10.0.0.3).private_key"),
    ("ed25519", ("vehicle", 2, "colour"), 1, "vehicle[2].colour"),
    ("ed25519", ("swarm",), {"secret": "00" * 32}, "swarm"),
    ("hmac-sha256-128", ("swarm", "secret"), _DELETE, "swarm.secret"),
    ("hmac-sha256-128", ("swarm", "secret"), "ab" * 16, "swarm.secret"),
    ("hmac-sha256-128", ("vehicle", 1, "key_id"), 3, "vehicle[1] (10.0.0.2).key_id"),
    ("hmac-sha256-128", ("vehicle", 0, "public_key"), "00" * 32, "vehicle[0].public_key"),
]


@pytest.mark.parametrize("scheme,path,value,entry", BAD_KEYRINGS)
def test_bad_keyring_raises_typed_error_naming_the_entry(tmp_path, scheme, path, value, entry):
    f = tmp_path / "bad.toml"
    f.write_text(_to_toml(_set(_doc(scheme), path, value)))
    with pytest.raises(KeyringError) as exc:
        load_keyring(f)
    assert exc.value.entry == entry
    assert entry in str(exc.value) and str(f) in str(exc.value)
    assert isinstance(exc.value, ConfigError)


def _to_toml(doc: dict) -> str:
    """A parsed keyring document back to TOML (inline tables), for mutated documents."""
    def val(v):
        if isinstance(v, str):
            return '"' + v + '"'
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + "}"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return str(v)
    return "\n".join(f"{k} = {val(v)}" for k, v in doc.items()) + "\n"


def test_missing_keyring_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_keyring(tmp_path / "none.toml")


def test_verifier_needs_public_keys_or_the_swarm_secret():
    ring = generate_keyring(IDS, seed=1)
    no_pk = dataclasses.replace(ring, vehicles={
        **ring.vehicles, "10.0.0.2": dataclasses.replace(ring.vehicles["10.0.0.2"],
                                                         public_key=None)})
    with pytest.raises(KeyringError, match=r"10\.0\.0\.2\.public_key"):
        BeaconVerifier(no_pk)
    hm = generate_keyring(IDS, "hmac-sha256-128", seed=1)
    with pytest.raises(KeyringError, match=r"swarm\.secret"):
        BeaconVerifier(dataclasses.replace(hm, swarm_secret=None))


def test_signer_needs_its_private_key():
    ring = generate_keyring(IDS, seed=1)
    with pytest.raises(KeyringError):
        BeaconSigner(ring.public(), "10.0.0.1")
    with pytest.raises(KeyringError):
        BeaconSigner(ring, "10.0.0.9")
    with pytest.raises(BeaconFormatError, match="d_id"):
        BeaconSigner(ring, "10.0.0.1").sign(_beacon("10.0.0.2"))


def test_keys_command_writes_loadable_keyrings(tmp_path, capsys):
    out = tmp_path / "keys"
    assert main(["keys", "generate", "--out", str(out), "--vehicles", "10.0.0.1, 10.0.0.2",
                 "--seed", "9", "--public"]) == 0
    ring = load_keyring(out / "keyring.toml")
    assert ring == generate_keyring(["10.0.0.1", "10.0.0.2"], seed=9)
    assert load_keyring(out / "public.toml") == ring.public()
    assert f"wrote {out / 'keyring.toml'}" in capsys.readouterr().out
    assert main(["keys", "generate", "--out", str(out), "--vehicles", "10.0.0.1,x"]) == 2
    assert "vehicle[1].d_id" in capsys.readouterr().err
    hmac = tmp_path / "hmac"
    assert main(["keys", "generate", "--out", str(hmac), "--vehicles", "10.0.0.1",
                 "--scheme", "hmac", "--seed", "9"]) == 0
    assert load_keyring(hmac / "keyring.toml").scheme == "hmac-sha256-128"


# ----------------------------------------------------------------------------- verdicts


def _kinds(counters: AuthCounters) -> dict[str, int]:
    return {k: v for k, v in counters.as_dict().items() if v}


@pytest.mark.parametrize("scheme", SCHEMES)
def test_each_attack_is_rejected_and_counted_under_its_kind(scheme):
    ring = generate_keyring(IDS, scheme, seed=3)
    thief = generate_keyring(["10.0.0.1", "10.9.9.9"], scheme, seed=99)  # keys not provisioned
    honest = BeaconSigner(ring, "10.0.0.1")
    insider = BeaconSigner(ring, "10.0.0.3")  # a swarm member signing with its own key
    rx = BeaconVerifier(ring.public())
    t = 10.0
    good = honest.sign(_beacon(seq=7, t=t))
    assert rx.verify(good, t + 0.01).accepted
    p2 = honest.sign(_beacon(seq=8, t=t + 0.1))
    attacks = {
        "unsigned": [encode(_beacon(seq=9, t=t + 0.1))],
        "malformed": [b"", b"\x02", good[:-1], good + b"\0", bytes(113)],
        # forged: edited body (position) with a repaired CRC; flipped tag bit; tag of another
        # D-ID moved onto this one; wrong key epoch; a thief's key for a provisioned D-ID
        "forged": [
            _recrc(p2[:20] + bytes([p2[20] ^ 1]) + p2[21:]),
            _recrc(p2[:50] + bytes([p2[50] ^ 0x80]) + p2[51:]),
            _recrc(signed_prefix(_beacon(seq=10, t=t + 0.1), scheme, 0)
                   + insider.sign(_beacon("10.0.0.3", seq=10, t=t + 0.1))[45:]),
            _recrc(p2[:43] + bytes([1]) + p2[44:]),
            BeaconSigner(thief, "10.0.0.1").sign(_beacon(seq=11, t=t + 0.1)),
        ],
        "unknown_sender": [BeaconSigner(thief, "10.9.9.9").sign(_beacon("10.9.9.9", 1, t))],
        "replayed": [good, good],
        "stale": [honest.sign(_beacon(seq=20, t=t - 0.6))],
        "future": [honest.sign(_beacon(seq=21, t=t + 0.2))],
    }
    if scheme == "ed25519":  # scheme confusion: an HMAC tag under a swarm secret
        other = generate_keyring(IDS, "hmac-sha256-128", seed=3)
        attacks["forged"].append(BeaconSigner(other, "10.0.0.1").sign(_beacon(seq=12, t=t)))
    for kind, packets in attacks.items():
        before = rx.counters.as_dict()
        for p in packets:
            v = rx.verify(p, t + 0.1)
            assert v.kind == kind and v.beacon is None, (kind, v)
        after = rx.counters.as_dict()
        assert after[kind] - before[kind] == len(packets)
    # the honest next beacon still goes through after all that
    assert rx.verify(p2, t + 0.1).accepted
    assert rx.counters.accepted == 2
    assert rx.counters.rejected == sum(len(p) for p in attacks.values())


def test_replay_after_state_expiry_is_stale_and_rebooted_sender_recovers():
    ring = generate_keyring(IDS, "hmac-sha256-128", seed=3)
    s, rx = BeaconSigner(ring, "10.0.0.1"), BeaconVerifier(ring)
    pol = rx.policy
    assert rx.verify(s.sign(_beacon(seq=1000, t=1.0)), 1.0).accepted
    # a reboot resets the counter: refused as a replay while the old state can still matter …
    assert rx.verify(s.sign(_beacon(seq=0, t=1.2)), 1.2).kind == "replayed"
    # … heard again once the newest accepted beacon is older than max_age (old ones are stale)
    t = 1.0 + pol.max_age_s + 0.01
    assert rx.verify(s.sign(_beacon(seq=1, t=t)), t).accepted
    assert rx.verify(s.sign(_beacon(seq=1000, t=1.0)), t).kind == "stale"


def _oracle(events, window):
    """RFC 4303 anti-replay as a set (independent of the bitmask): accept a number that is
    newer than the highest accepted (serial arithmetic), or within the window below it and
    never accepted before."""
    accepted, highest, out = set(), None, []
    for seq in events:
        if highest is None:
            ok = True
        else:
            ahead = (seq - highest) % 2**32
            behind = (highest - seq) % 2**32
            ok = (0 < ahead < 2**31) or (behind < window and seq not in accepted)
        if ok:
            accepted.add(seq)
            if highest is None or 0 < (seq - highest) % 2**32 < 2**31:
                highest = seq
        out.append(ok)
    return out


@settings(max_examples=200, deadline=None)
@given(base=st.sampled_from([0, 1000, 2**32 - 40]),
       steps=st.lists(st.integers(-80, 80), min_size=1, max_size=60),
       window=st.sampled_from([1, 8, 64]))
def test_replay_window_matches_set_oracle(base, steps, window):
    ring = generate_keyring(IDS, "hmac-sha256-128", seed=3)
    s = BeaconSigner(ring, "10.0.0.1")
    rx = BeaconVerifier(ring, FreshnessPolicy(replay_window=window))
    seqs = [(base + k) % 2**32 for k in np.cumsum(steps) % 400]  # wraps near 2³² for the last base
    got = [rx.verify(s.sign(_beacon(seq=q, t=5.0)), 5.0).accepted for q in seqs]
    assert got == _oracle(seqs, window)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_lossy_reordered_stream_all_honest_accepted_all_replays_rejected(scheme):
    # 12 senders at 10 Hz for 20 s; each packet lost with p = 0.3, delivered after a delay
    # uniform in [0, 0.35] s (< max_age 0.5 s, and reorders up to 4 packets ≪ window 64); the
    # receiver clock runs 40 ms behind the senders' (within the 50 ms skew allowance).
    rng = np.random.default_rng(8)
    ids = [f"10.1.0.{i}" for i in range(1, 13)]
    ring = generate_keyring(ids, scheme, seed=8)
    signers = {d: BeaconSigner(ring, d) for d in ids}
    rx = BeaconVerifier(ring.public())
    sent = []
    for d in ids:
        phase = rng.uniform(0, 0.1)
        for k in range(200):
            t = phase + 0.1 * k
            if rng.random() >= 0.3:
                sent.append((t + rng.uniform(0, 0.35), signers[d].sign(_beacon(d, k, t))))
    # a recorder plays every packet back 1–100 ms after its first arrival (age ≤ 0.35 + 0.1 s,
    # still within max_age, so only the sequence check can catch it)
    events = [(a, p, False) for a, p in sent]
    events += [(a + rng.uniform(0.001, 0.1), p, True) for a, p in sent]
    events.sort(key=lambda x: x[0])
    clock_offset = -0.04
    for arrival, p, replay in events:
        assert rx.verify(p, arrival + clock_offset).kind == ("replayed" if replay else "accepted")
    assert rx.counters == AuthCounters(accepted=len(sent), replayed=len(sent))
    # the whole recording played back a second after the end: every packet stale
    t_end = events[-1][0] + 1.0
    assert all(rx.verify(p, t_end).kind == "stale" for _, p in sent)
    assert rx.counters == AuthCounters(accepted=len(sent), replayed=len(sent), stale=len(sent))


# ----------------------------------------------------------------------------- sensor suite


def _paper_pair_flight(keyring, seed=11, steps=180, replay=False):
    """The paper pair flying trial 0 (kinematic truth from the scenario references, 10 Hz)."""
    trial = paper_trial(0, seed)
    specs = [VehicleSensors("m300", "10.0.0.1", "quadrotor", (140, 143, 148), rtk=True),
             VehicleSensors("zf_f1200", "10.0.0.2", "hexacopter", (20, 20, 20))]
    suite = SensorSuite(specs, SensorsConfig(), seed, keyring=keyring)
    q = np.array([0.0, 0.0, 0.0, 1.0])
    recs, replays = [], []
    for k in range(steps):
        t = 0.1 * k
        states = []
        for v in trial.vehicles:
            r = v.trajectory.sample(t)
            states.append(VehicleState(v.name, t, r.position, r.velocity, q, np.zeros(3)))
        new = suite.observe(t, states).beacons
        recs.extend(new)
        if replay:  # an attacker plays each packet it overheard back 50 ms later
            replays += [suite.verifiers[r.receiver].verify(r.packet, t + 0.05) for r in new]
    return suite, recs, replays


@pytest.mark.parametrize("scheme", SCHEMES)
def test_authenticated_paper_flight_accepts_every_honest_beacon(scheme):
    ring = generate_keyring(["10.0.0.1", "10.0.0.2"], scheme, seed=5)
    plain_suite, plain, _ = _paper_pair_flight(None)
    suite, signed, _ = _paper_pair_flight(ring)
    # authentication changes the bytes on the air and nothing else: the same receptions
    assert len(signed) > 20
    assert [dataclasses.replace(r, packet=b"") for r in signed] == [
        dataclasses.replace(r, packet=b"") for r in plain]
    assert all(r.packet[0] == 2 for r in signed) and all(len(r.packet) != PACKET_SIZE
                                                         for r in signed)
    total = suite.verifiers["m300"].counters + suite.verifiers["zf_f1200"].counters
    assert total == AuthCounters(accepted=len(signed))
    assert plain_suite.verifiers == {}
    # with packets replayed 50 ms after they were sent: the same honest receptions, and every
    # replay rejected as such; the whole recording played back after the flight: all stale
    suite, again, replays = _paper_pair_flight(ring, replay=True)
    assert again == signed
    assert [v.kind for v in replays] == ["replayed"] * len(signed)
    for r in signed:
        assert suite.verifiers[r.receiver].verify(r.packet, 18.0 + 0.5).kind == "stale"
    total = suite.verifiers["m300"].counters + suite.verifiers["zf_f1200"].counters
    assert total == AuthCounters(accepted=len(signed), replayed=len(signed), stale=len(signed))


def test_suite_refuses_a_keyring_without_the_senders_keys():
    ring = generate_keyring(["10.0.0.1", "10.0.0.2"], seed=5)
    with pytest.raises(KeyringError):
        _paper_pair_flight(ring.public(), steps=1)


def test_shared_tag_cache_changes_no_verdict():
    # three receivers hear the same broadcasts, with forgeries and replays mixed in: with one
    # shared cache each gives exactly the verdicts it gives alone, and tags are checked once
    ring = generate_keyring(IDS, seed=12)
    signers = [BeaconSigner(ring, d) for d in IDS]
    rng = np.random.default_rng(3)
    stream = []
    for k in range(40):
        s = signers[k % 3]
        p = s.sign(_beacon(s.d_id, k // 3, 1.0 + 0.1 * k))
        stream.append((1.0 + 0.1 * k, p))
        if rng.random() < 0.3:  # an edited copy with its CRC repaired
            i = int(rng.integers(4, len(p) - 4))
            stream.append((1.0 + 0.1 * k, _recrc(p[:i] + bytes([p[i] ^ 0x10]) + p[i + 1:])))
        if rng.random() < 0.3:
            stream.append(stream[int(rng.integers(len(stream)))])
    cache = TagCache()
    alone = [BeaconVerifier(ring.public()) for _ in range(3)]
    shared = [BeaconVerifier(ring.public(), tag_cache=cache) for _ in range(3)]
    for t, p in sorted(stream, key=lambda x: x[0]):
        for a, b in zip(alone, shared, strict=True):
            assert a.verify(p, t) == b.verify(p, t)
    assert all(a.counters == b.counters for a, b in zip(alone, shared, strict=True))
    assert alone[0].counters.forged > 0 and alone[0].counters.replayed > 0
    assert cache.misses > 0 and cache.hits >= 2 * cache.misses
