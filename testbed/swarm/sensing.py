r"""Feature-level sensing for the swarm study: what each UAV's VD sees and what its AD says.

No images are rendered at this scale: every UAV's **VD** is drawn from the performance of our
sensor models (:class:`CameraPerformance`, the radar's parameters), vectorised over all
observer/target pairs at each VD epoch; its **AD** is what the beacons it decoded through the
simulated network say.

VD (per observer, per epoch at ``vd_rate_hz``):

- **Radar** (:class:`testbed.sensing.radar.RadarConfig`, its documented parameters): a target with
  ``min_range ≤ r ≤ max_range`` and elevation in the FOV (all azimuths) is detected with
  Pd(r) (logistic fall-off); noise σ_r, σ_θ, σ_φ (Gaussian); clutter: Poisson(λ) false alarms
  per scan, uniform in the FOV volume. No radial velocity is handed on (a VD P-ID carries a
  3-D velocity or none).
- **Cameras**: ``camera_count`` level-stabilised cameras spaced evenly in azimuth from the
  heading (default 6 — an assumption standing for surround vision, as the synthetic swarm's
  360° coverage; with 1 camera only the forward one), each with the DJI Zenmuse H20 wide
  camera's FOV (diagonal 82.9°, 4:3 sensor → 70.5° × 55.8°). A target in a camera's FOV and in
  a distance bin of :class:`CameraPerformance` is detected with that bin's recall; range
  ``r̂ = r·exp(N(0, σ_ln))`` (range from the box size, multiplicative), bearing σ in elevation
  and σ/cos φ in azimuth; wing-type label right with the detector's class accuracy, colour
  right with ``colour_accuracy``; false positives Poisson(fp per frame) per camera, uniform in
  the camera volume.
- **Coverage** (``vd_coverage``): ``"ring"`` (default) — the cameras' vertical FOV limits
  what they see to elevations within ±27.9° of the level plane, which is only sin 27.9° = 47 %
  of all directions (the radar adds ±15° within 30 m); ``"sphere"`` — surround vision covering
  every elevation too (assumption, as :mod:`testbed.experiments.synthetic_swarm`, which has no
  elevation limit,
  and as the paper's simulation, whose scaled image samples see every neighbour), the cameras'
  azimuth layout and per-bin performance unchanged.
- **One VD P-ID per target per epoch** (a detection-level fusion assumed upstream): the
  radar's polar measurement when the radar detects it, else the camera's; the camera's labels
  when a camera detects it. False alarms are extra P-IDs (truth −1).

AD: beacons carry the sender's GNSS fix (:class:`SwarmGnss`: the Gauss–Markov bias + white
noise model of :mod:`testbed.sensing.gnss`, standalone preset) and its airframe and colour labels;
the receiver adds the RSSI the network's PHY drew (log-distance shadowing σ = 5/√10 dB, the
paper's) and the RSSI range from :meth:`LogDistanceChannel.range_from_rssi`.
:class:`BeaconInbox` keeps, per receiver, the latest beacon of every sender and hands the new
ones to the mapper as :class:`~pipeline.pids.ADPID` records; a beacon whose reported position
lies farther than ``gate_m`` from the receiver's own fix cannot match anything its VD sees and is
not handed on (a cost cut, not a model change: ``gate_m`` = 120 m = the VD reach of 80 m + the
12 m a neighbour moves relative to the receiver in the shortest beacon interval (0.1 s at 120 m/s
closing speed) + 3σ of two standalone GNSS errors (≈ 25 m); a beacon beyond it cannot belong to
anything the VD sees).

Units: m, s, rad, m/s, dBm. Arrays are (n, 3) world ENU unless stated.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from pipeline.pids import ADPID, VDPID, PolarMeasurement
from testbed.errors import ConfigError
from testbed.sensing.gnss import STANDALONE, GnssErrorModel
from testbed.sensing.radar import RadarConfig
from testbed.sensing.radio import LogDistanceChannel

WINGS = ("quad", "hex", "fixed")
# the synthetic swarm's mix (testbed.experiments.synthetic_swarm), an assumption
WING_P = (0.6, 0.3, 0.1)
COLOURS = ("black", "white", "grey", "red")


def h20_wide_fov_deg() -> tuple[float, float]:
    """(horizontal, vertical) FOV [deg] of the H20 wide camera: diagonal 82.9° (DJI spec) on a
    4:3 sensor (4056 × 3040 px), tan(h/2) = tan(d/2)·4/5, tan(v/2) = tan(d/2)·3/5."""
    t = math.tan(math.radians(82.9) / 2)
    return 2 * math.degrees(math.atan(t * 0.8)), 2 * math.degrees(math.atan(t * 0.6))


@dataclasses.dataclass(frozen=True)
class CameraPerformance:
    """Camera VD performance per distance bin (the detector eval's bins, 3–10 … 40–80 m).

    ``bins_m``: (lo, hi) [m]; ``recall``: detection probability per bin; ``sigma_ln``: σ of
    ln(r̂/r); ``bearing_sigma_deg``: σ of elevation (azimuth: σ/cos φ);
    ``false_positives_per_frame``; ``class_accuracy``: share of detections with the right wing
    type; ``source``: where the numbers came from.

    Defaults (ASSUMPTIONS until ``dpi-testbed detector eval`` has written its JSON): recall
    0.95, 0.95, 0.90, 0.70 (a small-object detector losing the 5–10 px boxes beyond 40 m);
    σ_ln 0.10 (range from a box of known span with unknown attitude: the shape factor's spread);
    bearing σ 0.33° = hypot(gimbal yaw calibration σ 0.3° of
    :class:`detectors.vd_features.CalibrationSigma`, box-centre σ 1 px at f = 453 px, i.e.
    0.13°); 0.05 false positives per frame; class accuracy 0.9.
    """

    bins_m: tuple[tuple[float, float], ...] = ((3.0, 10.0), (10.0, 20.0), (20.0, 40.0),
                                               (40.0, 80.0))
    recall: tuple[float, ...] = (0.95, 0.95, 0.90, 0.70)
    sigma_ln: float = 0.10
    bearing_sigma_deg: float = 0.33
    false_positives_per_frame: float = 0.05
    class_accuracy: float = 0.9
    source: str = "assumption (detector eval not yet available)"

    def __post_init__(self):
        if len(self.bins_m) != len(self.recall) or not self.bins_m:
            raise ConfigError("camera performance: one recall per distance bin needed")
        edges = [b for pair in self.bins_m for b in pair]
        if any(b < 0 for b in edges) or any(lo >= hi for lo, hi in self.bins_m) or \
                any(self.bins_m[k][1] > self.bins_m[k + 1][0] for k in range(len(self.bins_m) - 1)):
            raise ConfigError(f"camera performance: bins must be increasing, got {self.bins_m}")
        if any(not 0 <= r <= 1 for r in self.recall):
            raise ConfigError(f"camera performance: recall must be in [0, 1], got {self.recall}")
        for name in ("sigma_ln", "bearing_sigma_deg", "false_positives_per_frame"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"camera performance: {name} must be >= 0, got {v}")
        if not 0 <= self.class_accuracy <= 1:
            raise ConfigError(f"camera performance: class_accuracy in [0, 1], got "
                              f"{self.class_accuracy}")

    @property
    def max_range_m(self) -> float:
        return self.bins_m[-1][1]

    @property
    def min_range_m(self) -> float:
        return self.bins_m[0][0]

    def recall_at(self, r: np.ndarray) -> np.ndarray:
        """Detection probability at ranges ``r`` [m] (any shape): the bin's recall, 0 outside."""
        r = np.asarray(r, float)
        out = np.zeros(r.shape)
        for (lo, hi), rec in zip(self.bins_m, self.recall, strict=True):
            out[(r >= lo) & (r < hi)] = rec
        return out

    @classmethod
    def from_eval(cls, path: str | Path, features_path: str | Path | None = None
                  ) -> CameraPerformance:
        """Read ``detector_eval.json`` (``dpi-testbed detector eval``: ``recall_by_range``,
        ``false_positives_per_frame``, ``class_accuracy``) and the VD-feature errors — from
        ``features_path`` or, when the eval holds them, its ``vd_errors_with_calibration_error``
        (else ``vd_errors_perfect_calibration``) — ``all.range_rel_error_median`` and
        ``all.bearing_error_deg_median``. A median |error| of a Gaussian is 0.6745 σ (σ_ln ≈ σ of
        the relative error for small errors); the bearing error is a 2-D angle whose median is
        1.1774 σ per axis (Rayleigh). Missing values keep the defaults (named in ``source``)."""
        base = cls()
        try:
            ev = json.loads(Path(path).read_text())
            bins = tuple((float(b["range_m"][0]), float(b["range_m"][1]))
                         for b in ev["recall_by_range"])
            rec = tuple(float(b["recall"]) if b["recall"] is not None else 0.0
                        for b in ev["recall_by_range"])
        except (OSError, KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"detector eval {path}: unreadable ({exc})") from None
        kw = {"bins_m": bins, "recall": rec}
        if ev.get("false_positives_per_frame") is not None:
            kw["false_positives_per_frame"] = float(ev["false_positives_per_frame"])
        if ev.get("class_accuracy") is not None:
            kw["class_accuracy"] = float(ev["class_accuracy"])
        src = f"recall/fp/class accuracy from {path}"
        fe, fsrc = None, None
        try:
            if features_path is not None:
                fe, fsrc = json.loads(Path(features_path).read_text()), str(features_path)
            else:
                for key in ("vd_errors_with_calibration_error", "vd_errors_perfect_calibration"):
                    if ev.get(key):
                        fe, fsrc = ev[key], f"{path} ({key})"
                        break
            if fe is not None:
                allb = fe["all"]
                kw["sigma_ln"] = float(allb["range_rel_error_median"]) / 0.6745
                kw["bearing_sigma_deg"] = float(allb["bearing_error_deg_median"]) / 1.1774
        except (OSError, KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"VD feature errors {fsrc or features_path}: unreadable "
                              f"({exc})") from None
        if fe is not None:
            src += f"; σ_ln and bearing σ from {fsrc}"
        else:
            src += f"; σ_ln {base.sigma_ln} and bearing σ {base.bearing_sigma_deg}° assumed"
        return cls(**kw, source=src)


@dataclasses.dataclass(frozen=True)
class SensingConfig:
    """VD/AD sensing parameters (module docstring gives the model and sources).

    ``vd_rate_hz`` = 10: the radar's scan rate (RadarConfig.update_hz) and a 10 Hz camera
    pipeline (assumption). ``colour_accuracy`` = 0.9: assumption (the synthetic swarm's).
    ``gate_m`` = 120 m: AD prefilter radius (module docstring). ``gnss``: standalone preset.
    ``vd_coverage``: ``"ring"`` or ``"sphere"`` (module docstring).
    """

    radar: RadarConfig = dataclasses.field(default_factory=RadarConfig)
    camera: CameraPerformance = dataclasses.field(default_factory=CameraPerformance)
    camera_count: int = 6
    camera_hfov_deg: float = dataclasses.field(default_factory=lambda: h20_wide_fov_deg()[0])
    camera_vfov_deg: float = dataclasses.field(default_factory=lambda: h20_wide_fov_deg()[1])
    colour_accuracy: float = 0.9
    vd_rate_hz: float = 10.0
    gate_m: float = 120.0
    gnss: GnssErrorModel = STANDALONE
    vd_coverage: str = "ring"

    def __post_init__(self):
        if self.vd_coverage not in ("ring", "sphere"):
            raise ConfigError(f"sensing.vd_coverage must be 'ring' or 'sphere', got "
                              f"{self.vd_coverage!r}")
        if isinstance(self.camera_count, bool) or not isinstance(self.camera_count, int) or \
                self.camera_count < 0:
            raise ConfigError(f"sensing.camera_count must be an integer >= 0, got "
                              f"{self.camera_count!r}")
        if not (0 < self.camera_hfov_deg <= 360 and 0 < self.camera_vfov_deg < 180):
            raise ConfigError(f"sensing: camera FOV out of range: {self.camera_hfov_deg}°, "
                              f"{self.camera_vfov_deg}°")
        if not 0 <= self.colour_accuracy <= 1:
            raise ConfigError(f"sensing.colour_accuracy must be in [0, 1], got "
                              f"{self.colour_accuracy}")
        if not self.vd_rate_hz > 0:
            raise ConfigError(f"sensing.vd_rate_hz must be > 0, got {self.vd_rate_hz}")
        if not self.gate_m > 0:
            raise ConfigError(f"sensing.gate_m must be > 0 m, got {self.gate_m}")

    @property
    def vd_reach_m(self) -> float:
        """Largest range [m] at which anything is detected."""
        cam = self.camera.max_range_m if self.camera_count else 0.0
        return max(cam, self.radar.max_range_m)


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles [rad] wrapped to (−π, π]."""
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


@dataclasses.dataclass
class Detections:
    """One epoch's VD for every observer: per observer the list of VD P-IDs and, for scoring
    only, the true node index of each (−1: false alarm)."""

    pids: list[list[VDPID]]
    truth: list[list[int]]


class VDSensing:
    """Draws every observer's VD at one epoch (see the module docstring).

    ``wings``/``colours``: true labels per node (lists of n strings).
    """

    def __init__(self, config: SensingConfig, wings: list[str], colours: list[str]):
        self.c = config
        self.wings, self.colours = wings, colours
        self._el_r = config.radar.elevation_limits_rad
        self._sig = config.radar.sigmas

    def sense(self, t: float, positions: np.ndarray, velocities: np.ndarray,
              rng: np.random.Generator) -> Detections:
        """VD of all n observers at time ``t`` [s] from true ``positions``/``velocities`` (n, 3)."""
        c, rc = self.c, self.c.radar
        n = positions.shape[0]
        rel = positions[None, :, :] - positions[:, None, :]  # [observer, target]
        r = np.linalg.norm(rel, axis=2)
        np.fill_diagonal(r, np.inf)
        with np.errstate(invalid="ignore"):
            phi = np.arcsin(np.clip(rel[:, :, 2] / r, -1.0, 1.0))
        theta = np.arctan2(rel[:, :, 1], rel[:, :, 0])
        heading = np.arctan2(velocities[:, 1], velocities[:, 0])
        # radar
        in_r = (r >= rc.min_range_m) & (r <= rc.max_range_m) & (phi >= self._el_r[0]) & \
            (phi <= self._el_r[1])
        pd_r = np.where(in_r, rc.detection_probability(np.where(in_r, r, 0.0)), 0.0)
        radar_hit = rng.random((n, n)) < pd_r
        # cameras
        if c.camera_count:
            spacing = 2 * np.pi / c.camera_count
            off = wrap(theta - heading[:, None])
            k = np.round(off / spacing)
            in_c = np.abs(wrap(off - k * spacing)) <= math.radians(c.camera_hfov_deg) / 2
            if c.vd_coverage == "ring":
                in_c &= np.abs(phi) <= math.radians(c.camera_vfov_deg) / 2
            elif c.camera_count * c.camera_hfov_deg >= 360:
                in_c[:] = True
            pd_c = np.where(in_c & np.isfinite(r), c.camera.recall_at(np.where(in_c, r, 0.0)),
                            0.0)
            cam_hit = rng.random((n, n)) < pd_c
        else:
            cam_hit = np.zeros((n, n), bool)
        seen = radar_hit | cam_hit
        obs, tgt = np.nonzero(seen)
        m = obs.size
        use_radar = radar_hit[obs, tgt]
        rr, th, ph = r[obs, tgt], theta[obs, tgt], phi[obs, tgt]
        z = rng.standard_normal((m, 3))
        cam = c.camera
        sb = math.radians(cam.bearing_sigma_deg)
        cos_ph = np.maximum(np.cos(ph), 1e-3)
        r_m = np.where(use_radar, rr + self._sig[0] * z[:, 0], rr * np.exp(cam.sigma_ln * z[:, 0]))
        r_m = np.maximum(r_m, 0.0)
        s_th = np.where(use_radar, self._sig[1], sb / cos_ph)
        s_ph = np.where(use_radar, self._sig[2], sb)
        th_m = wrap(th + s_th * z[:, 1])
        ph_m = ph + s_ph * z[:, 2]
        s_r = np.where(use_radar, self._sig[0], r_m * cam.sigma_ln)
        labelled = cam_hit[obs, tgt]
        u = rng.random((m, 4))
        pms = PolarMeasurement.many(r_m, th_m, ph_m, s_r, s_th, s_ph)
        wings, colours = [None] * m, [None] * m
        for q in np.flatnonzero(labelled).tolist():
            j = int(tgt[q])
            wings[q] = self._label(self.wings[j], WINGS, u[q, 0], u[q, 1], cam.class_accuracy)
            colours[q] = self._label(self.colours[j], COLOURS, u[q, 2], u[q, 3],
                                     c.colour_accuracy)
        records = VDPID.many(t, pms, wings, colours,
                             ["radar" if r else "camera" for r in use_radar.tolist()],
                             cam.class_accuracy, c.colour_accuracy)
        pids: list[list[VDPID]] = [[] for _ in range(n)]
        truth: list[list[int]] = [[] for _ in range(n)]
        for i, j, rec in zip(obs.tolist(), tgt.tolist(), records, strict=True):
            pids[i].append(rec)
            truth[i].append(j)
        self._false_alarms(t, n, pids, truth, rng)
        return Detections(pids, truth)

    @staticmethod
    def _label(true: str, classes, u_ok: float, u_pick: float, accuracy: float) -> str:
        if u_ok < accuracy:
            return true
        others = [x for x in classes if x != true]
        return others[min(int(u_pick * len(others)), len(others) - 1)]

    def _false_alarms(self, t, n, pids, truth, rng) -> None:
        c, rc, cam = self.c, self.c.radar, self.c.camera
        n_radar = rng.poisson(rc.clutter_rate_per_scan, n)
        n_cam = rng.poisson(cam.false_positives_per_frame * c.camera_count, n) \
            if c.camera_count else np.zeros(n, np.int64)
        el_c = math.radians(c.camera_vfov_deg) / 2 if c.vd_coverage == "ring" else math.pi / 2
        specs = ((n_radar, rc.min_range_m, rc.max_range_m, self._el_r, "radar"),
                 (n_cam, cam.min_range_m, cam.max_range_m, (-el_c, el_c), "camera"))
        for counts, r0, r1, (e0, e1), src in specs:
            for i in np.flatnonzero(counts):
                k = int(counts[i])
                r = np.cbrt(r0**3 + (r1**3 - r0**3) * rng.random(k))  # density ∝ r²
                th = rng.uniform(-np.pi, np.pi, k)
                ph = np.arcsin(rng.uniform(np.sin(e0), np.sin(e1), k))
                for q in range(k):
                    if src == "radar":
                        s = self._sig
                        pm = PolarMeasurement(float(r[q]), float(th[q]), float(ph[q]),
                                              float(s[0]), float(s[1]), float(s[2]))
                    else:
                        sb = math.radians(cam.bearing_sigma_deg)
                        pm = PolarMeasurement(float(r[q]), float(th[q]), float(ph[q]),
                                              float(r[q] * cam.sigma_ln),
                                              sb / max(math.cos(ph[q]), 1e-3), sb)
                    pids[i].append(VDPID(t, polar=pm, source=src))
                    truth[i].append(-1)


class SwarmGnss:
    """GNSS fixes of all n nodes: per node a Gauss–Markov bias (stationary start) advanced
    exactly over the time since its previous fix, plus white position and velocity noise
    (:class:`testbed.sensing.gnss.GnssErrorModel`). Each node's fixes must come in non-decreasing
    time."""

    def __init__(self, n: int, model: GnssErrorModel, rng: np.random.Generator):
        self.model, self.rng = model, rng
        self.bias = model.bias_sigma * rng.standard_normal((n, 3))
        self.t = np.zeros(n)
        # the model's per-axis σ (bias, white position, velocity), made once: the model is frozen
        self._sigmas = model.bias_sigma, model.white_sigma, model.velocity_sigma

    def fix(self, nodes, t: float, true_pos: np.ndarray, true_vel: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        """Measured (position, velocity), each (k, 3), of distinct ``nodes`` (k,) at ``t`` [s]
        from their true states (k, 3)."""
        nodes = np.atleast_1d(np.asarray(nodes, np.intp))
        dt = t - self.t[nodes]
        if (dt < -1e-12).any():
            raise ConfigError(f"gnss: fix at t={t} s precedes a node's previous fix")
        tau = self.model.bias_time_constant_s
        bias_sigma, white_sigma, velocity_sigma = self._sigmas
        d = np.maximum(dt, 0.0)
        phi = np.exp(-d / tau)[:, None]
        q = np.sqrt(-np.expm1(-2.0 * d / tau))[:, None]
        k = nodes.size
        # the bias, white position and velocity draws in one call: the generator fills the
        # array in order, so they are the three draws of (k, 3) one after the other
        z = self.rng.standard_normal((3, k, 3))
        self.bias[nodes] = phi * self.bias[nodes] + q * bias_sigma * z[0]
        self.t[nodes] = t
        pos = np.asarray(true_pos, float).reshape(k, 3) + self.bias[nodes] + white_sigma * z[1]
        vel = np.asarray(true_vel, float).reshape(k, 3) + velocity_sigma * z[2]
        return pos, vel

    @property
    def fresh_state_cov(self) -> np.ndarray:
        """(6, 6) covariance [m², m²/s²] of a fix's error that its earlier fixes do not share:
        the white position and the velocity noise (the bias is nearly common: τ = 300 s)."""
        return np.diag(np.r_[self.model.white_sigma**2, self.model.velocity_sigma**2])

    @property
    def position_cov(self) -> np.ndarray:
        """(3, 3) covariance [m²] a fix reports: bias² + white² per axis."""
        return np.diag(self.model.bias_sigma**2 + self.model.white_sigma**2)

    @property
    def velocity_cov(self) -> np.ndarray:
        """(3, 3) velocity covariance [m²/s²]."""
        return np.diag(self.model.velocity_sigma**2)


@dataclasses.dataclass(frozen=True, slots=True)
class GnssBeacon:
    """Beacon content on the wire: sender ``node``, ``seq``, fix time ``t_s`` [s], GNSS
    ``position`` (3,) [m] and ``velocity`` (3,) [m/s]; ``position_cov`` (3, 3) [m²] the fix's
    reported covariance (None: the GNSS model's nominal one); ``packet`` the signed wire bytes
    when beacons are authenticated (:mod:`testbed.swarm.trust`)."""

    node: int
    seq: int
    t_s: float
    position: np.ndarray
    velocity: np.ndarray
    position_cov: np.ndarray | None = None
    packet: bytes | None = None


def d_id(node: int) -> str:
    """The D-ID (IPv4 address string) of node index ``node``: 10.0.(node // 256).(node % 256)."""
    return f"10.0.{node // 256}.{node % 256}"


def node_of(d: str) -> int:
    """Inverse of :func:`d_id`."""
    parts = d.split(".")
    return int(parts[2]) * 256 + int(parts[3])


class BeaconInbox:
    """Per receiver the latest decoded beacon of every sender (arrays (n, n)) and the ADPID
    records built from the new ones (module docstring).

    One validated :class:`ADPID` is built per beacon (sender, seq) and shared by its receivers;
    each receiver gets a shallow copy with its own RSSI range (the only receiver-specific
    field), which skips re-validating identical content. The beacons decoded since the last
    :meth:`take` are built together at the next one (:meth:`ADPID.many`: the GNSS model's
    covariances checked once per batch)."""

    def __init__(self, n: int, gnss: SwarmGnss, channel: LogDistanceChannel,
                 wings: list[str], colours: list[str], gate_m: float):
        self.seq = np.full((n, n), -1, np.int64)
        self.rssi = np.full((n, n), np.nan)
        self.position = np.full((n, n, 3), np.nan)  # [receiver, sender]: its latest beacon's
        self.new = np.zeros((n, n), bool)
        self.gnss, self.channel = gnss, channel
        self.wings, self.colours = wings, colours
        self.gate_m = gate_m
        self._ids = [d_id(i) for i in range(n)]
        self._beacons: dict[tuple[int, int], GnssBeacon] = {}
        self._base: dict[tuple[int, int], ADPID] = {}
        self._unbuilt: list[tuple[int, int]] = []  # decoded, no ADPID yet

    def on_beacon(self, receivers: np.ndarray, rssi_dbm: np.ndarray, b: GnssBeacon) -> None:
        """Record beacon ``b`` decoded by ``receivers`` (k,) with powers ``rssi_dbm`` (k,)."""
        j = b.node
        self.seq[receivers, j] = b.seq
        self.rssi[receivers, j] = rssi_dbm
        self.position[receivers, j] = b.position
        self.new[receivers, j] = True
        self._beacons[(j, b.seq)] = b
        self._unbuilt.append((j, b.seq))
        if len(self._beacons) > 64 * self.seq.shape[0]:
            self._prune(b.t_s - 5.0)

    def _prune(self, t_min: float) -> None:
        old = [k for k, b in self._beacons.items() if b.t_s < t_min]
        for k in old:
            del self._beacons[k]
            self._base.pop(k, None)

    def _adpid(self, j: int, seq: int) -> ADPID:
        key = (j, seq)
        a = self._base.get(key)
        if a is None:
            b = self._beacons[key]
            cov = self.gnss.position_cov if b.position_cov is None else b.position_cov
            a = ADPID(self._ids[j], float(b.t_s), b.position, cov,
                      b.velocity, self.gnss.velocity_cov, self.wings[j], self.colours[j])
            self._base[key] = a
        return a

    def _build_unbuilt(self) -> None:
        """The ADPIDs of the beacons decoded since the last build that carry the nominal GNSS
        covariance, in one :meth:`ADPID.many` (the others are built one by one in
        :meth:`_adpid`)."""
        keys = [k for k in self._unbuilt if k not in self._base and k in self._beacons
                and self._beacons[k].position_cov is None]
        self._unbuilt.clear()
        if not keys:
            return
        bs = [self._beacons[k] for k in keys]
        js = [k[0] for k in keys]
        built = ADPID.many([self._ids[j] for j in js], [b.t_s for b in bs],
                           [b.position for b in bs], self.gnss.position_cov,
                           [b.velocity for b in bs], self.gnss.velocity_cov,
                           [self.wings[j] for j in js], [self.colours[j] for j in js])
        self._base.update(zip(keys, built, strict=True))

    def take(self, i: int, own_position: np.ndarray) -> list[ADPID]:
        """ADPIDs of the beacons receiver ``i`` decoded since the last call, within ``gate_m``
        of ``own_position`` (3,) [m]; marks them taken."""
        return self.take_many([i], np.reshape(own_position, (1, 3)))[0]

    def take_many(self, receivers, own_positions: np.ndarray) -> list[list[ADPID]]:
        """:meth:`take` of each of the distinct ``receivers`` (k,) at its own position
        ``own_positions`` (k, 3) [m], in one pass over all of them: the same lists, in order."""
        rx = np.asarray(receivers, np.intp).reshape(-1)
        own = np.asarray(own_positions, float)
        if own.shape != (rx.size, 3):
            raise ConfigError(f"take_many: own_positions must be ({rx.size}, 3), got "
                              f"{own.shape}")
        if np.unique(rx).size != rx.size:
            raise ConfigError("take_many: receivers must be distinct")
        if self._unbuilt:
            self._build_unbuilt()
        out: list[list[ADPID]] = [[] for _ in range(rx.size)]
        q, js = np.nonzero(self.new[rx])  # q: position in rx; each receiver's senders in order
        if q.size == 0:
            return out
        ii = rx[q]
        self.new[ii, js] = False
        seqs = self.seq[ii, js]
        keep = np.linalg.norm(self.position[ii, js] - own[q], axis=1) <= self.gate_m
        q, ii, js, seqs = q[keep], ii[keep], js[keep], seqs[keep]
        if q.size == 0:
            return out
        rng_m = self.channel.range_from_rssi(self.rssi[ii, js])
        sigma = rng_m * self.channel.sigma_ln_range
        base = self._base
        for k, j, sq, r, sr in zip(q.tolist(), js.tolist(), seqs.tolist(), rng_m.tolist(),
                                   sigma.tolist(), strict=True):
            a = object.__new__(ADPID)  # a shallow copy (copy.copy's cost, less its dispatch)
            d = a.__dict__
            d.update((base.get((j, sq)) or self._adpid(j, sq)).__dict__)
            d["rssi_range"] = r
            d["rssi_range_sigma"] = sr
            out[k].append(a)
        return out
