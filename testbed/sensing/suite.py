"""Per-vehicle sensor suites: from the world and the vehicles' true states at time t to the
epoch's raw observations (GNSS fixes, received beacons with RSSI, radar detections, LRF shots),
and CSV writers for them.

Use::

    suite = SensorSuite([vehicle_sensors(m300, "10.0.0.1", rtk=True, radar=True,
                                         lrf_target="zf1200"),
                         vehicle_sensors(zf, "10.0.0.2")], load_sensors_config(path), seed, world)
    log = SensorLog()
    for each epoch:  log.add(suite.observe(world.time, [m300.state(), zf.state()]))
    log.write(out_dir)        # radar.csv, beacons.csv, lrf.csv, gnss.csv

Call :meth:`SensorSuite.observe` with non-decreasing times, at least as often as the fastest
sensor (radar 10 Hz, beacons up to 10 Hz); a sensor fires on the first epoch at or after it is
due. Each vehicle's sensors draw from their own generator, seeded from ``(seed, vehicle index,
sensor)``, so the same seed gives the same numbers and adding a sensor does not shift the others.

Beacons travel as bytes: the sender encodes (:mod:`testbed.trust.wire`), the channel decides per
receiver whether the packet arrives and with what RSSI (:mod:`testbed.sensing.radio`), the receiver
decodes. Propagation and MAC delay are not modelled here (the swarm network simulation owns
them): a beacon is received in the epoch it is sent.

With a ``keyring`` (:mod:`testbed.trust.auth`) every sender signs its beacons (version-2
packets) and every receiver verifies them with its own :class:`~testbed.trust.auth.
BeaconVerifier` (``suite.verifiers[name]``, whose ``counters`` count accepted and rejected
packets by kind); only accepted beacons are reported.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from testbed.errors import ConfigError
from testbed.io import atomic
from testbed.io.config import from_mapping, load_toml
from testbed.io.geodesy import GeodeticOrigin
from testbed.io.paths import CONFIGS_DIR
from testbed.sensing.beacon import (
    BeaconIntervalConfig,
    BeaconScheduler,
    colour_to_rgb8,
    make_beacon,
    neighbourhood_relative_speed,
)
from testbed.sensing.gnss import GnssErrorModel, GnssFix, GnssReceiver, RtkErrorModel
from testbed.sensing.lrf import LaserRangeFinder, LrfConfig, LrfMeasurement
from testbed.sensing.radar import CsmRadar, RadarConfig, RadarDetection, RadarTarget
from testbed.sensing.radio import LogDistanceChannel
from testbed.sensing.rssi_ranging import CalibrationPlan
from testbed.sim.state import VehicleState
from testbed.sim.world import World
from testbed.trust.wire import Beacon, decode, encode

if TYPE_CHECKING:
    from testbed.trust.auth import BeaconSigner, BeaconVerifier, FreshnessPolicy, Keyring

#: The documented defaults file (its values equal the built-in defaults).
DEFAULT_SENSORS_TOML = CONFIGS_DIR / "sensors.toml"

#: radar.csv — one row per detection; angles in rad in the observer's local level frame; truth =
#: the vehicle that caused it (empty for clutter), evaluation only.
RADAR_COLUMNS = ["t", "observer", "range_m", "azimuth_rad", "elevation_rad",
                 "radial_velocity_m_s", "truth"]
#: beacons.csv — one row per received beacon: reception time, receiver, the decoded fields,
#: RSSI, and for evaluation the true sender and true sender–receiver distance.
BEACON_COLUMNS = ["t", "receiver", "d_id", "seq", "beacon_t", "lat_deg", "lon_deg", "height_m",
                  "speed_m_s", "course_rad", "vertical_speed_m_s", "airframe", "colour",
                  "rssi_dbm", "truth_sender", "true_distance_m"]
#: lrf.csv — one row per shot; range_m empty without a return; hit/true_range_m evaluation only.
LRF_COLUMNS = ["t", "observer", "target", "range_m", "hit", "true_range_m"]
#: gnss.csv — one row per fix: measured ENU position/velocity and the bias (evaluation only).
GNSS_COLUMNS = ["t", "vehicle", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s",
                "bias_x_m", "bias_y_m", "bias_z_m"]


@dataclasses.dataclass(frozen=True)
class SensorsConfig:
    """All sensor settings; each table documents its defaults and their sources."""

    radio: LogDistanceChannel = dataclasses.field(default_factory=LogDistanceChannel)
    gnss: GnssErrorModel = dataclasses.field(default_factory=GnssErrorModel)
    gnss_rtk: RtkErrorModel = dataclasses.field(default_factory=RtkErrorModel)
    beacon: BeaconIntervalConfig = dataclasses.field(default_factory=BeaconIntervalConfig)
    radar: RadarConfig = dataclasses.field(default_factory=RadarConfig)
    lrf: LrfConfig = dataclasses.field(default_factory=LrfConfig)
    calibration: CalibrationPlan = dataclasses.field(default_factory=CalibrationPlan)


def load_sensors_config(path: str | Path | None = None) -> SensorsConfig:
    """Read ``configs/sensors.toml``-style tables; None gives the built-in defaults."""
    if path is None:
        return SensorsConfig()
    return from_mapping(SensorsConfig, load_toml(path), str(path))


@dataclasses.dataclass(frozen=True)
class VehicleSensors:
    """What one vehicle carries: its D-ID (IPv4), airframe kind and sRGB colour for beacons,
    its PyBullet body (for occlusion and LRF self-exclusion), RTK or standalone GNSS, a CSM
    radar or not, and the vehicle its LRF tracks (None: no LRF)."""

    name: str
    d_id: str
    airframe: str
    colour: tuple[int, int, int]
    body_id: int | None = None
    rtk: bool = False
    radar: bool = False
    lrf_target: str | None = None


def vehicle_sensors(vehicle: Any, d_id: str, *, rtk: bool = False, radar: bool = False,
                    lrf_target: str | None = None) -> VehicleSensors:
    """:class:`VehicleSensors` for a :class:`testbed.sim.vehicle.Vehicle` (name, airframe, body)."""
    return VehicleSensors(vehicle.name, d_id, vehicle.airframe.kind,
                          colour_to_rgb8(vehicle.airframe.colour), int(vehicle.body_id), rtk,
                          radar, lrf_target)


@dataclasses.dataclass(frozen=True)
class BeaconReception:
    """A beacon as received: decoded ``beacon``, the raw ``packet`` bytes, ``rssi_dbm``; and for
    evaluation ``truth_sender`` (vehicle name) and ``true_distance_m``."""

    t: float
    receiver: str
    beacon: Beacon
    packet: bytes
    rssi_dbm: float
    truth_sender: str
    true_distance_m: float


@dataclasses.dataclass(frozen=True)
class EpochObservations:
    """Everything the sensors produced at time ``t`` (s)."""

    t: float
    gnss: dict[str, GnssFix]
    beacons: list[BeaconReception]
    radar: list[RadarDetection]
    lrf: list[LrfMeasurement]


class _Gate:
    """Fires at multiples of 1/hz (the first epoch at or after each)."""

    def __init__(self, hz: float):
        self.hz = hz
        self.next = 0.0

    def fire(self, t: float) -> bool:
        if t + 1e-9 < self.next:
            return False
        self.next = (math.floor(t * self.hz + 1e-9) + 1) / self.hz
        return True


class SensorSuite:
    """The sensors of a set of vehicles. ``world`` (optional) enables radar occlusion and the
    LRF; ``origin`` defaults to the world's geodetic origin; ``keyring`` (optional) signs and
    verifies beacons under ``auth_policy`` (module docstring)."""

    def __init__(self, specs: Sequence[VehicleSensors], config: SensorsConfig | None = None,
                 seed: int = 0, world: World | None = None,
                 origin: GeodeticOrigin | None = None, *, keyring: Keyring | None = None,
                 auth_policy: FreshnessPolicy | None = None):
        self.config = config or SensorsConfig()
        self.world = world
        self.origin = origin or (world.config.origin if world is not None else GeodeticOrigin())
        self.specs = {s.name: s for s in specs}
        if len(self.specs) != len(specs):
            raise ConfigError("sensor suite: vehicle names must be unique")
        if len({s.d_id for s in specs}) != len(specs):
            raise ConfigError("sensor suite: D-IDs must be unique")
        cfg = self.config
        self._gnss: dict[str, GnssReceiver] = {}
        self._sched: dict[str, BeaconScheduler] = {}
        self._radar: dict[str, CsmRadar] = {}
        self._lrf: dict[str, tuple[LaserRangeFinder, _Gate]] = {}
        self._channel_rng: dict[str, np.random.Generator] = {}
        self._heard: dict[str, dict[str, tuple[float, np.ndarray]]] = {}
        for i, s in enumerate(specs):
            def rng(k: int, i: int = i) -> np.random.Generator:
                return np.random.default_rng([int(seed), i, k])

            self._gnss[s.name] = GnssReceiver(cfg.gnss_rtk if s.rtk else cfg.gnss, rng(0))
            self._sched[s.name] = BeaconScheduler(cfg.beacon, rng(1))
            self._channel_rng[s.name] = rng(2)  # shadowing of the packets this vehicle sends
            self._heard[s.name] = {}
            if s.radar:
                self._radar[s.name] = CsmRadar(cfg.radar, s.name, rng(3))
            if s.lrf_target is not None:
                if world is None:
                    raise ConfigError(f"sensor suite: {s.name}'s LRF needs a world to ray-test")
                self._lrf[s.name] = (LaserRangeFinder(cfg.lrf, s.name, s.body_id, rng(4)),
                                     _Gate(cfg.lrf.update_hz))
        self.signers: dict[str, BeaconSigner] = {}
        self.verifiers: dict[str, BeaconVerifier] = {}
        if keyring is not None:
            from testbed.trust.auth import BeaconSigner, BeaconVerifier, TagCache

            public, cache = keyring.public(), TagCache()  # one tag check per broadcast
            for s in specs:
                self.signers[s.name] = BeaconSigner(keyring, s.d_id)
                self.verifiers[s.name] = BeaconVerifier(public, auth_policy, cache)

    def observe(self, t: float, states: Iterable[VehicleState] | Mapping[str, VehicleState]
                ) -> EpochObservations:
        """Observations at time ``t`` (s) given every vehicle's true state."""
        st = dict(states) if isinstance(states, Mapping) else {s.name: s for s in states}
        missing = sorted(set(self.specs) - set(st))
        if missing:
            raise ConfigError(f"sensor suite: no state for {', '.join(missing)} at t={t}")
        fixes = {n: self._gnss[n].measure(st[n]) for n in self.specs}
        return EpochObservations(t, fixes, self._beacons(t, st, fixes), self._radar_scans(t, st),
                                 self._lrf_shots(t, st))

    def _beacons(self, t: float, st: dict[str, VehicleState], fixes: dict[str, GnssFix]
                 ) -> list[BeaconReception]:
        cfg, out = self.config, []
        for name, spec in self.specs.items():
            heard = {k: v for k, v in self._heard[name].items()
                     if t - v[0] <= cfg.beacon.neighbour_timeout_s}
            self._heard[name] = heard
            vrel = neighbourhood_relative_speed(
                fixes[name].velocity, np.array([v for _, v in heard.values()]).reshape(-1, 3))
            seq = self._sched[name].poll(t, vrel)
            if seq is None:
                continue
            beacon = make_beacon(fixes[name], spec.d_id, seq, self.origin, spec.airframe,
                                 spec.colour)
            signer = self.signers.get(name)
            packet = signer.sign(beacon) if signer is not None else encode(beacon)
            others = [n for n in self.specs if n != name]
            if not others:
                continue
            d = np.array([np.linalg.norm(st[n].position - st[name].position) for n in others])
            ok, rssi = cfg.radio.transmit(d, self._channel_rng[name])
            for k, rx in enumerate(others):
                if not ok[k]:
                    continue
                verifier = self.verifiers.get(rx)
                if verifier is None:
                    b = decode(packet)
                else:
                    verdict = verifier.verify(packet, t)
                    if verdict.beacon is None:
                        continue
                    b = verdict.beacon
                self._heard[rx][b.d_id] = (t, b.velocity_enu())
                out.append(BeaconReception(t, rx, b, packet, float(rssi[k]), name, float(d[k])))
        return out

    def _radar_scans(self, t: float, st: dict[str, VehicleState]) -> list[RadarDetection]:
        out: list[RadarDetection] = []
        client = self.world.client if self.world is not None else None
        for name, radar in self._radar.items():
            if not radar.due(t):
                continue
            targets = [RadarTarget(n, st[n].position, st[n].velocity, self.specs[n].body_id)
                       for n in self.specs if n != name]
            out.extend(radar.scan(t, st[name].position, st[name].velocity, targets, client,
                                  self.specs[name].body_id))
        return out

    def _lrf_shots(self, t: float, st: dict[str, VehicleState]) -> list[LrfMeasurement]:
        out = []
        for name, (lrf, gate) in self._lrf.items():
            target = self.specs[name].lrf_target
            if target not in st or not gate.fire(t):
                continue
            s = st[name]
            origin = s.position + s.rotation.apply(np.array(lrf.config.mount_offset_m))
            world = self.world
            if world is None:  # pragma: no cover - the constructor refuses an LRF without world
                raise ConfigError("sensor suite: LRF needs a world")
            out.append(lrf.measure_towards(world, t, origin, st[target].position, target))
        return out


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):  # includes numpy float64, whose repr is not a plain number
        return float(v) if math.isfinite(v) else ""
    return v


class SensorLog:
    """Rows of every epoch, written as radar.csv, beacons.csv, lrf.csv and gnss.csv."""

    def __init__(self, with_trial: bool = False) -> None:
        #: with_trial: every file gets a leading ``trial`` column (several trials in one log)
        self.with_trial = with_trial
        self.radar: list[list[Any]] = []
        self.beacons: list[list[Any]] = []
        self.lrf: list[list[Any]] = []
        self.gnss: list[list[Any]] = []

    def add(self, obs: EpochObservations, trial: int | None = None) -> None:
        """Append the epoch's rows; ``trial`` is required when the log was made ``with_trial``."""
        if self.with_trial and trial is None:
            raise ConfigError("sensor log: this log has a trial column; pass trial=")
        n0 = {k: len(getattr(self, k)) for k in ("radar", "beacons", "lrf", "gnss")}
        self._add_rows(obs)
        if self.with_trial:
            for k, start in n0.items():
                rows = getattr(self, k)
                for i in range(start, len(rows)):
                    rows[i].insert(0, int(trial))

    def _add_rows(self, obs: EpochObservations) -> None:
        for d in obs.radar:
            self.radar.append([d.t, d.observer, d.range_m, d.azimuth_rad, d.elevation_rad,
                               d.radial_velocity_m_s, d.truth])
        for r in obs.beacons:
            b = r.beacon
            self.beacons.append([
                r.t, r.receiver, b.d_id, b.seq, b.t, b.lat_deg, b.lon_deg, b.height_m,
                b.speed_m_s, b.course_rad, b.vertical_speed_m_s, b.airframe,
                "#{:02x}{:02x}{:02x}".format(*b.colour), r.rssi_dbm, r.truth_sender,
                r.true_distance_m])
        for m in obs.lrf:
            self.lrf.append([m.t, m.observer, m.target, m.range_m, m.hit, m.true_range_m])
        for f in obs.gnss.values():
            self.gnss.append([f.t, f.name, *map(float, f.position), *map(float, f.velocity),
                              *map(float, f.bias)])

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        """Write the four CSVs atomically into ``out_dir``; floats at full precision (repr)."""
        out = Path(out_dir)
        files = {"radar.csv": (RADAR_COLUMNS, self.radar),
                 "beacons.csv": (BEACON_COLUMNS, self.beacons),
                 "lrf.csv": (LRF_COLUMNS, self.lrf), "gnss.csv": (GNSS_COLUMNS, self.gnss)}
        paths = {}
        for fname, (cols, rows) in files.items():
            if self.with_trial:
                cols = ["trial", *cols]
            paths[fname] = atomic.write_csv(out / fname, cols,
                                            ([_cell(v) for v in row] for row in rows), "{!r}")
        return paths
