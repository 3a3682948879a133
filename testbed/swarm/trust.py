r"""Trust in the swarm study: fault injection and authenticated beacons on a run.

:class:`SwarmTrust` is what one method's simulation (:class:`~testbed.swarm.simulation.MethodSim`)
calls where each input enters; it is built only when the run's
:class:`~testbed.swarm.study.StudyConfig` has ``faults`` or ``auth`` set (otherwise the study
runs exactly as before, draw for draw).

Faults (:class:`testbed.trust.faults.FaultConfig`, one :class:`~testbed.trust.faults.FaultInjector`
per
method simulation, seeded from the run, so every method of a run sees the same fault draws as
long as it sees the same inputs):

- **sender** (:meth:`SwarmTrust.outgoing`, every method): the GNSS outage of the sender's fix
  (``drop``: no fix, so the beacon is not sent; ``hold``: the last fix dead-reckoned, its
  covariance grown) and the sender's clock offset on the beacon's time stamp
  (:meth:`~testbed.trust.faults.FaultInjector.sender_fix`); then the beacon is signed (``auth``).
- **channel** (:meth:`SwarmTrust.incoming`, the DPI methods' beacon input): packet loss and
  Gilbert–Elliott burst loss drawn per (sender, receiver) link for every receiver that decoded
  the broadcast (:meth:`~testbed.trust.faults.FaultInjector.link_lost`); these are losses on top of
  the network's own collisions and fading. The feedback/broadcast EC traffic is not faulted.
- **VD** (:meth:`SwarmTrust.vd`): detector misses and sensor dropouts (``camera``/``radar``
  spans, all observers) on each observer's VD P-IDs
  (:meth:`~testbed.trust.faults.FaultInjector.vd`).
- **receiver** (:meth:`SwarmTrust.ad`): a beacon stamp from the future (clock offset) is clamped
  or dropped before it reaches the mapper (:meth:`~testbed.trust.faults.FaultInjector.at_receiver`).
- **mobility** (:func:`apply_manoeuvres`): a manoeuvre changes the shared true paths, so every
  method and every sensor sees it.

Not modelled: a GNSS outage of the observer's own fix (the mapper's observer state).

Authentication (``auth`` = ``ed25519`` or ``hmac``, :mod:`testbed.trust.auth`, real crypto):
every sender signs a version-2 wire packet (:mod:`testbed.trust.wire`: ENU → WGS84 through the
default :class:`~testbed.io.geodesy.GeodeticOrigin`, the quantisation of the wire format) and the
beacon's MSDU grows to the signed size (113 or 65 bytes + 28 bytes UDP/IPv4 instead of 46 + 28:
more airtime). Every DPI receiver runs its own :class:`~testbed.trust.auth.BeaconVerifier`
(freshness window, anti-replay state, tag) on the packet and hands the mapper the decoded
content (back to ENU) only if accepted; the wire carries no accuracy, so a held fix (GNSS
outage, ``hold``) reaches the receiver with the nominal covariance. With ``shared_tag_cache``
(default, as :class:`~testbed.sensing.suite.SensorSuite`) the receivers of one broadcast share the
tag check (:class:`~testbed.trust.auth.TagCache`: identical verdicts, one signature check per
packet instead of one per receiver: a real receiver checks every packet, the simulation need
not); each receiver still decodes the packet and runs its freshness and replay checks.
The simulation keyring is derived from the run's seed (:func:`~testbed.trust.auth.
generate_keyring` with a seed: simulations only). The wire format has no fixed-wing airframe
code: a ``fixed`` UAV is sent as ``multirotor`` (the mapper takes the labels from the inbox's
table, so this changes nothing it sees).

``auth`` = ``unsigned`` sends the same wire packets in version 1 (no tag; every receiver inside
the gate parses the packet): the baseline that isolates what the signatures cost from what the
wire format (ENU ⇄ WGS84, quantisation, packing) costs. ``none`` (default) hands the fix over
as an object, as the study did before authentication existed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from testbed.errors import ConfigError
from testbed.io.geodesy import GeodeticOrigin
from testbed.swarm.beacons import UDP_IPV4_HEADER_BYTES
from testbed.swarm.sensing import GnssBeacon, SwarmGnss, d_id, node_of
from testbed.trust.auth import (
    SCHEME_NAMES,
    VERDICTS,
    BeaconSigner,
    BeaconVerifier,
    FreshnessPolicy,
    TagCache,
    generate_keyring,
)
from testbed.trust.faults import FaultConfig, FaultInjector
from testbed.trust.wire import (
    PACKET_SIZE,
    TAG_SIZES,
    Beacon,
    BeaconFormatError,
    course_from_velocity,
    decode,
    decode_signed,
    encode,
)

#: ``--auth`` names → :mod:`testbed.trust.auth` schemes (None: unsigned beacons; ``unsigned``
#: sends version-1 wire packets, ``none`` passes the fix as an object, as before)
AUTH = {"none": None, "unsigned": None, **SCHEME_NAMES}
#: swarm wing labels → wire airframe names (module docstring: no fixed-wing code on the wire)
WIRE_AIRFRAME = {"quad": "quadrotor", "hex": "hexacopter", "fixed": "multirotor"}
#: swarm colour labels → sRGB 0–255
WIRE_COLOUR = {"black": (0, 0, 0), "white": (255, 255, 255), "grey": (128, 128, 128),
               "red": (255, 0, 0)}
_SIGNED_EXTRA = 3 + 4  # scheme, key id, tag length; the version-2 checksum (beacon_wire)


def beacon_msdu_bytes(auth: str) -> int:
    """Beacon MSDU [bytes] under ``auth``: wire packet + 28-byte UDP/IPv4 header."""
    scheme = AUTH[auth]
    if scheme is None:
        return PACKET_SIZE + UDP_IPV4_HEADER_BYTES
    return PACKET_SIZE - 4 + _SIGNED_EXTRA + TAG_SIZES[scheme] + UDP_IPV4_HEADER_BYTES


def check_targets(faults: FaultConfig, n: int, where: str) -> None:
    """Raise :class:`ConfigError` if a fault names a D-ID that is not one of nodes 0…n−1."""
    names = [m.d_id for m in faults.manoeuvres] + [s.target for s in faults.gnss_outages] + \
        [d for d, _ in faults.clock_offsets]
    for name in names:
        if name is None:
            continue
        try:
            k = node_of(name)
            ok = 0 <= k < n and d_id(k) == name
        except (ValueError, IndexError):
            ok = False
        if not ok:
            raise ConfigError(f"{where}: fault target {name!r} is not the D-ID of one of the "
                              f"{n} UAVs (10.0.0.0 … {d_id(n - 1)})")


def apply_manoeuvres(paths, faults: FaultConfig) -> None:
    """Apply every manoeuvre of ``faults`` to the sampled ``paths`` (in place)."""
    for m in faults.manoeuvres:
        paths.apply_manoeuvre(node_of(m.d_id), m)


@dataclasses.dataclass(frozen=True)
class _Fix:
    """A sender's fix as :class:`~testbed.trust.faults.FaultInjector` handles it."""

    d_id: str
    t: float
    position: np.ndarray
    position_cov: np.ndarray
    velocity: np.ndarray
    velocity_cov: np.ndarray


class SwarmTrust:
    """Faults and authentication of one method simulation (module docstring).

    ``n`` UAVs labelled ``wings``/``colours``; ``gnss`` the run's GNSS model (its reported
    covariances); ``seed`` the run's trust seed; ``auth`` one of :data:`AUTH`; ``verify``:
    whether this method's receivers consume beacons (the DPI methods); ``gate_m`` [m] the AD
    gate (:class:`~testbed.swarm.sensing.SensingConfig`)."""

    def __init__(self, n: int, faults: FaultConfig | None, auth: str, gnss: SwarmGnss,
                 wings: Sequence[str], colours: Sequence[str], seed: np.random.SeedSequence,
                 verify: bool, shared_tag_cache: bool = True, gate_m: float = 120.0):
        if auth not in AUTH:
            raise ConfigError(f"study.auth must be one of {', '.join(AUTH)}, got {auth!r}")
        s_fault, s_keys = seed.spawn(2)
        self.faults = None if faults is None else FaultInjector(faults,
                                                                np.random.default_rng(s_fault))
        self.gnss, self.wings, self.colours = gnss, wings, colours
        self._ids = [d_id(i) for i in range(n)]
        self.scheme = AUTH[auth]
        self.wire = auth != "none"
        self.consume = verify
        self.signers: list[BeaconSigner] = []
        self.verifiers: list[BeaconVerifier] = []
        self.suppressed = 0
        self.gated = 0
        self.gate_m = gate_m
        if self.wire:
            self.origin = GeodeticOrigin()
        if self.scheme is not None:
            key_seed = int(s_keys.generate_state(1, np.uint64)[0])
            ring = generate_keyring(self._ids, self.scheme, seed=key_seed)
            self.signers = [BeaconSigner(ring, d) for d in self._ids]
            if verify:
                public, policy = ring.public(), FreshnessPolicy()
                cache = TagCache() if shared_tag_cache else None
                self.verifiers = [BeaconVerifier(public, policy, cache) for _ in range(n)]

    # -- sender -------------------------------------------------------------------------------
    def outgoing(self, b: GnssBeacon) -> GnssBeacon | None:
        """Beacon ``b`` as its sender sends it: sender faults, then signed; None: not sent."""
        if self.faults is not None:
            g = self.gnss
            fix = self.faults.sender_fix(_Fix(self._ids[b.node], b.t_s, b.position,
                                              g.position_cov, b.velocity, g.velocity_cov))
            if fix is None:
                self.suppressed += 1
                return None
            b = GnssBeacon(b.node, b.seq, fix.t, fix.position, fix.velocity,
                           position_cov=fix.position_cov)
        if self.wire:
            w = self._wire(b)
            b = dataclasses.replace(b, packet=self.signers[b.node].sign(w) if self.signers
                                    else encode(w))
        return b

    def _wire(self, b: GnssBeacon) -> Beacon:
        lat, lon, h = (float(x) for x in self.origin.to_geodetic(b.position))
        speed, course, climb = course_from_velocity(b.velocity)
        return Beacon(self._ids[b.node], b.seq, float(b.t_s), lat, lon, h, speed, course, climb,
                      WIRE_AIRFRAME[self.wings[b.node]], WIRE_COLOUR[self.colours[b.node]])

    # -- channel and receivers ----------------------------------------------------------------
    def incoming(self, t_s: float, receivers: np.ndarray, rssi_dbm: np.ndarray, b: GnssBeacon,
                 positions: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, GnssBeacon | None]:
        """Of the ``receivers`` (k,) that decoded ``b`` at ``t_s`` [s] with ``rssi_dbm`` (k,):
        those whose link did not lose it and whose verifier accepted it, their RSSI, and the
        beacon as they read it (decoded from the wire under auth; None if nobody kept it).

        Under auth, ``positions`` (n, 3) [m] (the receivers' positions; the simulation passes
        the true ones) gate the signature check: a receiver farther than ``gate_m`` from the
        position the packet claims discards it unverified, as :class:`~testbed.swarm.sensing.
        BeaconInbox` would discard it later (a receiver decodes the cheap body first; a beacon
        beyond the gate cannot match anything its VD sees, so it is never trusted either)."""
        if self.faults is not None:
            keep = ~self.faults.link_lost(t_s, self._ids[b.node], receivers)
            receivers, rssi_dbm = receivers[keep], rssi_dbm[keep]
        if not (self.wire and self.consume) or receivers.size == 0:
            return receivers, rssi_dbm, b if receivers.size else None
        read = self._read(b.node, b.packet)
        if read is not None and positions is not None:
            near = np.linalg.norm(positions[receivers] - read.position, axis=1) <= self.gate_m
            receivers, rssi_dbm = receivers[near], rssi_dbm[near]
            self.gated += int(near.size - near.sum())
        keep = np.zeros(receivers.size, bool)
        if self.verifiers:
            for q, r in enumerate(receivers.tolist()):
                keep[q] = self.verifiers[r].verify(b.packet, t_s).accepted
        elif read is not None:  # unsigned: every receiver parses the packet itself, as a
            for q in range(receivers.size):  # verifier does (same bytes, same content)
                decode(b.packet)
                keep[q] = True
        if not keep.any():
            return receivers[keep], rssi_dbm[keep], None
        return receivers[keep], rssi_dbm[keep], read

    def _read(self, node: int, packet: bytes) -> GnssBeacon | None:
        """The packet's content in ENU as any receiver reads it (same bytes, same content;
        None if it does not decode: every verifier then counts it malformed)."""
        try:
            w = decode_signed(packet).beacon if self.scheme else decode(packet)
        except BeaconFormatError:
            return None
        return GnssBeacon(node, w.seq, w.t, self.origin.to_enu(w.geodetic()), w.velocity_enu())

    def vd(self, t: float, pids: list, truth: list) -> tuple[list, list]:
        """One observer's VD P-IDs and their truth labels after the VD faults."""
        if self.faults is None:
            return pids, truth
        return self.faults.vd(t, pids, truth)

    def ad(self, t: float, ads: list) -> list:
        """The AD P-IDs a receiver hands its mapper at ``t`` [s] (future stamps handled)."""
        if self.faults is None or not ads:
            return ads
        out = []
        for a in ads:
            a = self.faults.at_receiver(t, a)
            if a is not None:
                out.append(a)
        return out

    # -- result -------------------------------------------------------------------------------
    def row(self) -> dict:
        """Counters for the run's row: ``fault_*`` (:attr:`FaultInjector.counters`,
        ``fault_no_fix_beacons``) and ``auth_*`` (the receivers' summed
        :class:`~testbed.trust.auth.AuthCounters`; ``auth_gated_unverified``: receptions
        discarded beyond the gate before the check)."""
        row = {}
        if self.faults is not None:
            row.update({f"fault_{k}": int(v) for k, v in self.faults.counters.items()})
            row["fault_no_fix_beacons"] = self.suppressed
        if self.wire:
            row["auth_gated_unverified"] = self.gated
        if self.scheme is not None:
            tot = {}
            for v in self.verifiers:
                for k, c in v.counters.as_dict().items():
                    tot[k] = tot.get(k, 0) + c
            row.update({f"auth_{k}": tot.get(k, 0) for k in VERDICTS})
        return row
