"""Authenticated beacons: keyrings, signing, and verification with replay and staleness checks.

Why: a beacon says "I am D-ID x and I am here". DPI-Mapping maps that D-ID onto what a camera
sees and sends emergency messages to it, so a receiver must know that the beacon came from x,
that it is not an old one played back, and that it is current.

Schemes (one interface, :data:`SCHEMES`; default :data:`DEFAULT_SCHEME` = ``"ed25519"``):

- ``ed25519`` — RFC 8032 signatures from the ``cryptography`` package, one key pair per vehicle.
  A receiver holds only public keys, so capturing one vehicle (or reading any receiver's
  keyring) lets an attacker sign as *that* vehicle only, whose key can then be revoked; every
  beacon is attributable to one key (non-repudiation). Cost: a 64-byte tag (113-byte packet)
  and a verification tens of times dearer than a plain decode (``dpi-testbed bench --only
  trust`` times it) — affordable on a companion computer, and the receiver drops stale and
  replayed packets before the signature check.
- ``hmac-sha256-128`` — RFC 2104 HMAC-SHA256 truncated to 128 bits (RFC 4868) under one swarm
  secret. Tag 16 bytes (65-byte packet), a MAC far cheaper than a signature; but every member
  holds the secret, so one captured vehicle (a D-ID thief) can forge beacons for *every* D-ID.
  Use it only where the airtime or CPU budget rules Ed25519 out and members are trusted.

In a simulation every receiver of a broadcast checks the same bytes; a shared
:class:`TagCache` checks each tag once (identical verdicts; :class:`~testbed.sensing.suite.
SensorSuite` uses one).

The tag covers ``DOMAIN`` + bytes 0–44 of the version-2 packet (:mod:`testbed.trust.wire`):
the whole body including D-ID, sequence number and timestamp, plus scheme, key id and tag
length, so a tag cannot be moved to another D-ID, another key epoch or another scheme.

Receiver checks (:class:`BeaconVerifier`), cheapest first; a packet is counted under the first
check it fails (:class:`AuthCounters`):

1. ``malformed`` — not a decodable version-1 or version-2 packet (:class:`BeaconFormatError`).
2. ``unsigned`` — a valid version-1 (unsigned) packet.
3. ``forged`` (scheme) — signed with a scheme other than the keyring's (downgrade/confusion).
4. ``unknown_sender`` — the D-ID is not in the keyring.
5. ``forged`` (key) — key id other than the D-ID's current one.
6. ``stale`` — timestamp older than ``max_age_s`` against the receiver clock; ``future`` — newer
   than the receiver clock by more than ``max_clock_skew_s``.
7. ``replayed`` — sequence number already accepted, or older than the newest accepted one by
   ``replay_window`` or more (the RFC 4303 §3.4.3 anti-replay sliding window: any newer number is
   accepted, so loss never locks a sender out; up to ``replay_window − 1`` reordering tolerated;
   serial-number arithmetic modulo 2³², RFC 1982, so the counter may wrap).
8. ``forged`` (tag) — the signature / MAC does not verify.

Only an accepted beacon updates the replay state. Once a D-ID's newest accepted timestamp is
older than ``max_age_s``, the sequence-number check is waived for it (every packet the state
protects against is then rejected as stale anyway, since an honest sender's timestamps grow with
its sequence numbers): a sender that rebooted with its counter at 0 is heard again after at
most ``max_age_s``, and its state restarts from that beacon.

Keys are cryptographic secrets, not simulation draws: :func:`generate_keyring` takes them from
the OS CSPRNG (:mod:`secrets`) unless given a ``seed``, in which case they are derived
deterministically (SHA-256 of the seed and D-ID) — reproducible simulations only, never flight.
"""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import ipaddress
import os
import secrets
from collections import OrderedDict
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from testbed.errors import ConfigError
from testbed.io import atomic
from testbed.io.config import load_toml
from testbed.trust.wire import (
    TAG_SIZES,
    VERSION,
    Beacon,
    BeaconFormatError,
    decode,
    decode_signed,
    encode_signed,
    signed_prefix,
)

#: signature schemes, and the default (module docstring says why)
SCHEMES = ("ed25519", "hmac-sha256-128")
DEFAULT_SCHEME = "ed25519"
#: the schemes' names on the command line (``keys generate --scheme``, ``swarm --auth``)
SCHEME_NAMES = {"ed25519": "ed25519", "hmac": "hmac-sha256-128"}
#: domain-separation prefix of every signed message (never sent): a tag made for a beacon cannot
#: be valid for another protocol that uses the same keys
DOMAIN = b"dpi-testbed beacon v2\x00"
KEYRING_FORMAT = 1
_KEY_SIZE = 32  # Ed25519 private seed and public key; HMAC swarm secret (= SHA-256 output)


class KeyringError(ConfigError):
    """A keyring file or entry is invalid; :attr:`entry` names it (e.g. ``vehicle[2].d_id``)."""

    def __init__(self, where: str, entry: str, problem: str):
        self.where, self.entry, self.problem = str(where), entry, problem
        super().__init__(f"{self.where}: keyring entry {entry}: {problem}")


# --------------------------------------------------------------------------- keyring


def scheme_of(name: str, option: str = "scheme") -> str:
    """The :data:`SCHEMES` entry of a command-line scheme name (:data:`SCHEME_NAMES`)."""
    try:
        return SCHEME_NAMES[name]
    except KeyError:
        raise ConfigError(f"{option}: unknown scheme {name!r} (known: "
                          f"{', '.join(SCHEME_NAMES)})") from None


@dataclasses.dataclass(frozen=True)
class VehicleKey:
    """One vehicle's entry: ``d_id`` (IPv4), current ``key_id`` (0–255); for Ed25519 its
    32-byte ``public_key`` and, only in the keyring of the vehicle itself (or a simulation's),
    its 32-byte ``private_key`` seed. HMAC entries carry no keys (the swarm secret signs)."""

    d_id: str
    key_id: int = 0
    public_key: bytes | None = None
    private_key: bytes | None = None


@dataclasses.dataclass(frozen=True)
class Keyring:
    """Keys of one swarm under one ``scheme``: ``vehicles`` by D-ID; for HMAC the 32-byte
    ``swarm_secret`` (every entry's key id must equal ``swarm_key_id``)."""

    scheme: str
    vehicles: Mapping[str, VehicleKey]
    swarm_secret: bytes | None = None
    swarm_key_id: int = 0

    def can_sign(self, d_id: str) -> bool:
        """Whether this keyring holds what ``d_id`` needs to sign."""
        if d_id not in self.vehicles:
            return False
        if self.scheme == "hmac-sha256-128":
            return self.swarm_secret is not None
        return self.vehicles[d_id].private_key is not None

    def public(self) -> Keyring:
        """The same keyring without private keys (what a pure receiver is given). An HMAC
        keyring keeps its secret: verifying needs it — the scheme's weakness."""
        return dataclasses.replace(self, vehicles={
            d: dataclasses.replace(v, private_key=None) for d, v in self.vehicles.items()})

    def to_toml(self) -> str:
        """The keyring as a TOML document (format in :func:`load_keyring`)."""
        lines = ["# dpi-testbed beacon keyring (testbed.trust.auth). Keep private keys and the",
                 "# swarm secret out of version control.",
                 f"format = {KEYRING_FORMAT}", f'scheme = "{self.scheme}"', ""]
        if self.swarm_secret is not None:
            lines += ["[swarm]", f"key_id = {self.swarm_key_id}",
                      f'secret = "{self.swarm_secret.hex()}"', ""]
        for v in self.vehicles.values():
            lines += ["[[vehicle]]", f'd_id = "{v.d_id}"', f"key_id = {v.key_id}"]
            if v.public_key is not None:
                lines.append(f'public_key = "{v.public_key.hex()}"')
            if v.private_key is not None:
                lines.append(f'private_key = "{v.private_key.hex()}"')
            lines.append("")
        return "\n".join(lines)


def _derived(seed: int, label: str, d_id: str) -> bytes:
    return hashlib.sha256(f"dpi-testbed sim key|{int(seed)}|{label}|{d_id}".encode()).digest()


def generate_keyring(d_ids: Iterable[str], scheme: str = DEFAULT_SCHEME,
                     seed: int | None = None, key_id: int = 0) -> Keyring:
    """A fresh keyring for vehicles ``d_ids`` (IPv4 strings) with private keys included.

    ``seed`` None: keys from :func:`secrets.token_bytes`; an integer: derived deterministically
    (simulations and tests only — anyone who knows the seed knows every key)."""
    ids = list(d_ids)
    where = "generate_keyring"
    if scheme not in SCHEMES:
        raise KeyringError(where, "scheme", f"unknown scheme {scheme!r} (known: "
                                            f"{', '.join(SCHEMES)})")
    if not ids:
        raise KeyringError(where, "vehicles", "no D-IDs given")
    _check_key_id(key_id, where, "key_id")
    vehicles: dict[str, VehicleKey] = {}
    for i, d in enumerate(ids):
        d = _check_d_id(d, where, f"vehicle[{i}].d_id")
        if d in vehicles:
            raise KeyringError(where, f"vehicle[{i}].d_id", f"{d} appears twice")
        if scheme == "ed25519":
            sk = _derived(seed, "ed25519", d) if seed is not None else secrets.token_bytes(32)
            pk = Ed25519PrivateKey.from_private_bytes(sk).public_key().public_bytes_raw()
            vehicles[d] = VehicleKey(d, key_id, pk, sk)
        else:
            vehicles[d] = VehicleKey(d, key_id)
    secret = None
    if scheme == "hmac-sha256-128":
        secret = _derived(seed, "swarm", "") if seed is not None else secrets.token_bytes(32)
    return Keyring(scheme, vehicles, secret, key_id)


def write_keyring(path: str | Path, keyring: Keyring) -> Path:
    """Write ``keyring`` as TOML, atomically; returns the path. A keyring holding private keys
    or the swarm secret is made readable by its owner only (mode 0600)."""
    out = atomic.write_text(Path(path), keyring.to_toml())
    if keyring.swarm_secret is not None or any(
            v.private_key is not None for v in keyring.vehicles.values()):
        os.chmod(out, 0o600)
    return out


def _check_d_id(value: Any, where: str, entry: str) -> str:
    if not isinstance(value, str):
        raise KeyringError(where, entry, f"expected an IPv4 address string, got {value!r}")
    try:
        return str(ipaddress.IPv4Address(value))
    except ValueError:
        raise KeyringError(where, entry, f"{value!r} is not an IPv4 address") from None


def _check_key_id(value: Any, where: str, entry: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
        raise KeyringError(where, entry, f"expected an integer in 0–255, got {value!r}")
    return value


def _hex_key(value: Any, where: str, entry: str) -> bytes:
    if not isinstance(value, str):
        raise KeyringError(where, entry, f"expected a hex string, got {value!r}")
    try:
        raw = bytes.fromhex(value)
    except ValueError:
        raise KeyringError(where, entry, "not a hexadecimal string") from None
    if len(raw) != _KEY_SIZE:
        raise KeyringError(where, entry, f"{len(raw)} bytes, expected {_KEY_SIZE}")
    return raw


def _vehicle_entry(item: Any, i: int, scheme: str, where: str) -> VehicleKey:
    name = f"vehicle[{i}]"
    if not isinstance(item, dict):
        raise KeyringError(where, name, f"expected a table, got {type(item).__name__}")
    allowed = {"d_id", "key_id"} | ({"public_key", "private_key"} if scheme == "ed25519"
                                    else set())
    unknown = sorted(set(item) - allowed)
    if unknown:
        raise KeyringError(where, f"{name}.{unknown[0]}", f"unknown key for scheme {scheme}")
    if "d_id" not in item:
        raise KeyringError(where, f"{name}.d_id", "missing")
    d_id = _check_d_id(item["d_id"], where, f"{name}.d_id")
    name = f"vehicle[{i}] ({d_id})"
    key_id = _check_key_id(item.get("key_id", 0), where, f"{name}.key_id")
    if scheme != "ed25519":
        return VehicleKey(d_id, key_id)
    if "public_key" not in item:
        raise KeyringError(where, f"{name}.public_key", "missing")
    pk = _hex_key(item["public_key"], where, f"{name}.public_key")
    try:
        Ed25519PublicKey.from_public_bytes(pk)
    except ValueError:
        raise KeyringError(where, f"{name}.public_key", "not a valid Ed25519 key") from None
    sk = None
    if "private_key" in item:
        sk = _hex_key(item["private_key"], where, f"{name}.private_key")
        if Ed25519PrivateKey.from_private_bytes(sk).public_key().public_bytes_raw() != pk:
            raise KeyringError(where, f"{name}.private_key", "does not match public_key")
    return VehicleKey(d_id, key_id, pk, sk)


def keyring_from_mapping(data: Any, where: str = "keyring") -> Keyring:
    """Build a :class:`Keyring` from a parsed TOML document (format in :func:`load_keyring`)."""
    if not isinstance(data, dict):
        raise KeyringError(where, "(document)", f"expected a table, got {type(data).__name__}")
    unknown = sorted(set(data) - {"format", "scheme", "swarm", "vehicle"})
    if unknown:
        raise KeyringError(where, unknown[0], "unknown top-level key")
    if data.get("format") != KEYRING_FORMAT:
        raise KeyringError(where, "format", f"expected {KEYRING_FORMAT}, got "
                                            f"{data.get('format')!r}")
    scheme = data.get("scheme")
    if scheme not in SCHEMES:
        raise KeyringError(where, "scheme", f"{scheme!r} is not one of {', '.join(SCHEMES)}")
    secret, swarm_key_id = None, 0
    swarm = data.get("swarm")
    if scheme == "hmac-sha256-128":
        if not isinstance(swarm, dict):
            raise KeyringError(where, "swarm", "hmac-sha256-128 needs a [swarm] table")
        extra = sorted(set(swarm) - {"key_id", "secret"})
        if extra:
            raise KeyringError(where, f"swarm.{extra[0]}", "unknown key")
        swarm_key_id = _check_key_id(swarm.get("key_id", 0), where, "swarm.key_id")
        if "secret" not in swarm:
            raise KeyringError(where, "swarm.secret", "missing")
        secret = _hex_key(swarm["secret"], where, "swarm.secret")
    elif swarm is not None:
        raise KeyringError(where, "swarm", "only the hmac-sha256-128 scheme has a swarm secret")
    items = data.get("vehicle")
    if not isinstance(items, list) or not items:
        raise KeyringError(where, "vehicle", "needs at least one [[vehicle]] table")
    vehicles: dict[str, VehicleKey] = {}
    for i, item in enumerate(items):
        v = _vehicle_entry(item, i, scheme, where)
        if v.d_id in vehicles:
            raise KeyringError(where, f"vehicle[{i}] ({v.d_id}).d_id", "appears twice")
        if secret is not None and v.key_id != swarm_key_id:
            raise KeyringError(where, f"vehicle[{i}] ({v.d_id}).key_id",
                               f"{v.key_id} differs from swarm.key_id {swarm_key_id}")
        vehicles[v.d_id] = v
    return Keyring(scheme, vehicles, secret, swarm_key_id)


def load_keyring(path: str | Path) -> Keyring:
    """Read a keyring TOML file. Format (version 1)::

        format = 1
        scheme = "ed25519"            # or "hmac-sha256-128"
        [swarm]                       # hmac-sha256-128 only
        key_id = 0                    # 0–255, the current epoch of the swarm secret
        secret = "<64 hex digits>"    # 32 bytes
        [[vehicle]]                   # one per D-ID
        d_id = "10.0.0.1"             # IPv4 address
        key_id = 0                    # 0–255, default 0 (= swarm.key_id under HMAC)
        public_key = "<64 hex>"       # ed25519 only: 32-byte raw public key (RFC 8032)
        private_key = "<64 hex>"      # ed25519, optional: the 32-byte private seed (signers)

    Any problem raises :class:`KeyringError` naming the entry (``vehicle[3] (10.0.0.4).
    public_key``); a missing file or bad TOML a :class:`~testbed.errors.ConfigError`."""
    return keyring_from_mapping(load_toml(path), str(path))


# --------------------------------------------------------------------------- sign / verify


class BeaconSigner:
    """Signs the beacons of vehicle ``d_id`` with its key from ``keyring``."""

    def __init__(self, keyring: Keyring, d_id: str):
        if not keyring.can_sign(d_id):
            raise KeyringError("signer", d_id, "not in the keyring, or its private key / the "
                                               "swarm secret is missing")
        self.keyring, self.d_id = keyring, d_id
        self.key_id = keyring.vehicles[d_id].key_id
        key = keyring.vehicles[d_id].private_key
        self._ed = Ed25519PrivateKey.from_private_bytes(key) if key is not None else None

    def sign(self, beacon: Beacon) -> bytes:
        """The version-2 packet of ``beacon`` (whose ``d_id`` must be this signer's)."""
        if beacon.d_id != self.d_id:
            raise BeaconFormatError("d_id", f"signer of {self.d_id} asked to sign for "
                                            f"{beacon.d_id}")
        prefix = signed_prefix(beacon, self.keyring.scheme, self.key_id)
        return encode_signed(prefix, compute_tag(self.keyring, self._ed, prefix))


def compute_tag(keyring: Keyring, ed_key: Ed25519PrivateKey | None, prefix: bytes) -> bytes:
    """The tag over ``DOMAIN + prefix``: an Ed25519 signature with ``ed_key`` or the truncated
    HMAC under the keyring's swarm secret."""
    if keyring.scheme == "ed25519":
        if ed_key is None:
            raise KeyringError("signer", "private_key", "missing")
        return ed_key.sign(DOMAIN + prefix)
    if keyring.swarm_secret is None:
        raise KeyringError("signer", "swarm.secret", "missing")
    mac = hmac.new(keyring.swarm_secret, DOMAIN + prefix, hashlib.sha256).digest()
    return mac[:TAG_SIZES["hmac-sha256-128"]]


@dataclasses.dataclass(frozen=True)
class FreshnessPolicy:
    """Receiver-side windows (assumptions, reasoned here; configurable).

    ``max_age_s`` = 0.5 s: ≫ the per-hop delay under load (several to tens of ms on a loaded
    802.11 link) and the 0.1 s beacon interval at 10 Hz, ≪ the time in which a position goes
    wrong by more than the ranging errors at stake (10 m at 20 m/s).
    ``max_clock_skew_s`` = 0.05 s: clocks are GNSS-disciplined (µs); 50 ms covers a receiver
    that loses GNSS time and free-runs for minutes at a 100 ppm crystal.
    ``replay_window`` = 64 sequence numbers: the RFC 4303 default; at 10 Hz it tolerates 6.4 s
    of reordering, far beyond ``max_age_s``, so reordered honest beacons are never refused."""

    max_age_s: float = 0.5
    max_clock_skew_s: float = 0.05
    replay_window: int = 64

    def __post_init__(self) -> None:
        if not self.max_age_s > 0:
            raise ConfigError(f"beacon auth: max_age_s must be > 0, got {self.max_age_s}")
        if not self.max_clock_skew_s >= 0:
            raise ConfigError(
                f"beacon auth: max_clock_skew_s must be >= 0, got {self.max_clock_skew_s}")
        if not 1 <= self.replay_window <= 2**16:
            raise ConfigError(
                f"beacon auth: replay_window must be in 1–65536, got {self.replay_window}")


#: verdict kinds (the module docstring gives the order of the checks)
VERDICTS = ("accepted", "malformed", "unsigned", "unknown_sender", "forged", "stale", "future",
            "replayed")


@dataclasses.dataclass
class AuthCounters:
    """How many packets a receiver accepted, and rejected by reason (see module docstring)."""

    accepted: int = 0
    malformed: int = 0
    unsigned: int = 0
    unknown_sender: int = 0
    forged: int = 0
    stale: int = 0
    future: int = 0
    replayed: int = 0

    @property
    def rejected(self) -> int:
        """All rejections."""
        return sum(getattr(self, k) for k in VERDICTS if k != "accepted")

    def __add__(self, other: AuthCounters) -> AuthCounters:
        return AuthCounters(**{k: getattr(self, k) + getattr(other, k) for k in VERDICTS})

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Verdict:
    """The outcome for one packet: ``kind`` (one of :data:`VERDICTS`), the ``beacon`` when
    accepted (else None), and a one-line ``reason``."""

    kind: str
    beacon: Beacon | None = None
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.kind == "accepted"


@dataclasses.dataclass
class _ReplayState:
    highest: int  # newest accepted sequence number
    mask: int  # bit i set: sequence number highest − i accepted (bit 0 = highest)
    newest_t: float  # largest accepted timestamp, s


class TagCache:
    """Results of tag checks by exact packet bytes, shared by the receivers of one simulation.

    A tag check is a pure function of the keyring and the bytes, so a packet that every
    receiver of a broadcast hears is checked once and looked up by the others: the verdicts are
    identical, only the simulation's CPU time drops (a real receiver checks every packet it
    gets). Holds the last ``maxsize`` results; must only be shared by verifiers of one keyring.
    """

    def __init__(self, maxsize: int = 4096):
        self.maxsize = maxsize
        self._results: OrderedDict[bytes, bool] = OrderedDict()
        self.hits = 0
        self.misses = 0

    def get(self, key: bytes) -> bool | None:
        r = self._results.get(key)
        if r is None:
            self.misses += 1
        else:
            self.hits += 1
            self._results.move_to_end(key)
        return r

    def put(self, key: bytes, ok: bool) -> None:
        self._results[key] = ok
        if len(self._results) > self.maxsize:
            self._results.popitem(last=False)


class BeaconVerifier:
    """One receiver's verifier: keys from ``keyring`` (public part suffices for Ed25519),
    windows from ``policy``; per-D-ID replay state; :attr:`counters` by verdict. ``tag_cache``
    (optional, :class:`TagCache`) shares tag-check results with the other receivers of a
    simulation."""

    def __init__(self, keyring: Keyring, policy: FreshnessPolicy | None = None,
                 tag_cache: TagCache | None = None):
        self.keyring = keyring
        self.policy = policy or FreshnessPolicy()
        self.counters = AuthCounters()
        self.tag_cache = tag_cache
        if keyring.scheme == "hmac-sha256-128" and keyring.swarm_secret is None:
            raise KeyringError("verifier", "swarm.secret", "hmac-sha256-128 needs the secret")
        missing = [d for d, v in keyring.vehicles.items() if v.public_key is None]
        if keyring.scheme == "ed25519" and missing:
            raise KeyringError("verifier", f"{missing[0]}.public_key", "missing")
        self._pub = {d: Ed25519PublicKey.from_public_bytes(v.public_key)
                     for d, v in keyring.vehicles.items() if v.public_key is not None}
        self._replay: dict[str, _ReplayState] = {}

    def verify(self, packet: bytes, t_rx: float) -> Verdict:
        """Check ``packet`` received at receiver time ``t_rx`` (s, the simulation clock of the
        receiver); count and return the verdict. Never raises on packet content."""
        v = self._check(packet, float(t_rx))
        setattr(self.counters, v.kind, getattr(self.counters, v.kind) + 1)
        return v

    def _check(self, packet: bytes, t_rx: float) -> Verdict:
        if isinstance(packet, memoryview):
            packet = packet.tobytes()
        version = packet[0] if isinstance(packet, bytes | bytearray) and packet else None
        try:
            if version == VERSION:
                decode(packet)
                return Verdict("unsigned", reason="version-1 packet without signature")
            sb = decode_signed(packet)
        except BeaconFormatError as exc:
            return Verdict("malformed", reason=str(exc))
        b, ring = sb.beacon, self.keyring
        if sb.scheme != ring.scheme:
            return Verdict("forged", reason=f"scheme {sb.scheme}, keyring uses {ring.scheme}")
        entry = ring.vehicles.get(b.d_id)
        if entry is None:
            return Verdict("unknown_sender", reason=f"D-ID {b.d_id} is not in the keyring")
        if sb.key_id != entry.key_id:
            return Verdict("forged", reason=f"key id {sb.key_id}, {b.d_id}'s is {entry.key_id}")
        pol = self.policy
        if t_rx - b.t > pol.max_age_s:
            return Verdict("stale", reason=f"{t_rx - b.t:.3f} s old > {pol.max_age_s} s")
        if b.t - t_rx > pol.max_clock_skew_s:
            return Verdict("future", reason=f"{b.t - t_rx:.3f} s ahead > {pol.max_clock_skew_s} s")
        state = self._replay.get(b.d_id)
        offset = None if state is None else _behind(state.highest, b.seq)
        # an expired state guards only against packets that are stale now (module docstring)
        expired = state is not None and t_rx - state.newest_t > pol.max_age_s
        if offset is not None and state is not None and not expired and (
                offset >= pol.replay_window or (offset >= 0 and state.mask >> offset & 1)):
            return Verdict("replayed", reason=f"seq {b.seq} already seen or older than the "
                                              f"window below {state.highest}")
        if not self._tag_ok(b.d_id, sb.signed_bytes, sb.tag):
            return Verdict("forged", reason=f"bad {sb.scheme} tag for {b.d_id}")
        self._replay[b.d_id] = _advance(state, b.seq, b.t, offset, pol.replay_window)
        return Verdict("accepted", b)

    def _tag_ok(self, d_id: str, signed: bytes, tag: bytes) -> bool:
        cache = self.tag_cache
        if cache is None:
            return self._check_tag(d_id, signed, tag)
        key = signed + tag
        ok = cache.get(key)
        if ok is None:
            ok = self._check_tag(d_id, signed, tag)
            cache.put(key, ok)
        return ok

    def _check_tag(self, d_id: str, signed: bytes, tag: bytes) -> bool:
        if self.keyring.scheme == "ed25519":
            try:
                self._pub[d_id].verify(tag, DOMAIN + signed)
            except InvalidSignature:
                return False
            return True
        expected = compute_tag(self.keyring, None, signed)
        return hmac.compare_digest(expected, tag)


def _behind(highest: int, seq: int) -> int:
    """How far ``seq`` lies behind ``highest`` in serial-number arithmetic modulo 2³² (RFC
    1982): 0 = equal, > 0 behind, < 0 ahead (newer)."""
    d = (highest - seq) % 2**32
    return d if d < 2**31 else d - 2**32


def _advance(state: _ReplayState | None, seq: int, t: float, offset: int | None,
             window: int) -> _ReplayState:
    full = (1 << window) - 1
    if state is None or offset is None or offset >= window:  # first, or sender restarted
        return _ReplayState(seq, 1, t)
    newest_t = max(state.newest_t, t)
    if offset < 0:  # newer: slide the window forward (a jump past the window clears it)
        mask = ((state.mask << -offset) | 1) & full if -offset < window else 1
        return _ReplayState(seq, mask, newest_t)
    return _ReplayState(state.highest, state.mask | (1 << offset), newest_t)

