r"""Synthetic swarms for testing and studying DPI-Mapping (no physics: kinematics and noise).

``K`` neighbours and one observer fly 3-D random waypoint in the paper's 600 × 600 × 150 m box
(speeds U[v_min, v_max], 5–20 m/s; start, waypoints and speeds drawn by the swarm study's
:class:`~testbed.swarm.mobility.WaypointDraws`), steering towards the waypoint with an
acceleration of at most ``a_max`` = 3 m/s² (an assumption: a multirotor does not turn
instantly).
Every epoch (``dt`` = 0.1 s, a 10 Hz VD) the observer gets:

* **VD P-IDs** of the neighbours it detects (probability ``p_detect``, 360° coverage — an
  assumption standing for several cameras): within ``radar_range`` (30 m) a radar detection
  (σ_r 0.2 m, σ_θ = σ_φ = 1°, relative velocity with σ 0.3 m/s per axis — assumptions for the
  CSM radar), beyond it a camera detection (bearing σ 0.3° in θ and φ; range from box size,
  σ_r = 5 % of r). Wing type and colour labels, right with probability ``label_accuracy``
  (0.9) and reported with that confidence.
* **Beacons** every ``beacon_period`` (1 s) per neighbour at a random phase, lost with
  probability ``beacon_loss`` (0.05): GNSS position = truth + a Gauss–Markov bias (σ 2 m
  horizontal, 3 m vertical, τ = 100 s) + white noise (σ 1 m), reported covariance the sum
  (``gnss_cov``) and its split (``bias_sigma``, ``white_sigma``: the generator knows its own
  error model); velocity with σ 0.3 m/s; airframe, colour; RSSI range = range·exp(N(0, σ_ln)),
  σ_ln = σ_dB ln10 / (10 n) with σ_dB = 5/√10 dB (paper) and n = 2.

The observer's own position is known exactly by default (``observer_gnss=False``) — an
assumption; with ``True`` it carries its own GNSS error (the same model: its Gauss–Markov bias
plus white noise), common to every VD point of an epoch, and reports it in
``ObserverState.position_cov`` with its split.
:mod:`testbed.experiments.mapping_study` runs mapper configurations over such swarms and scores
them.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.pids import ADPID, VDPID, ObserverState, PolarMeasurement
from testbed.swarm.mobility import WaypointDraws

WINGS = ("quad", "hex", "fixed")
WING_P = (0.6, 0.3, 0.1)
COLOURS = ("black", "white", "grey", "red")


@dataclasses.dataclass(frozen=True)
class SwarmConfig:
    """Parameters of :class:`SyntheticSwarm` (module docstring gives the sources)."""

    k: int = 20
    box: tuple[float, float, float] = (600.0, 600.0, 150.0)
    v_min: float = 5.0
    v_max: float = 20.0
    a_max: float = 3.0
    dt: float = 0.1
    p_detect: float = 0.95
    radar_range: float = 30.0
    camera_sigma_angle: float = float(np.deg2rad(0.3))
    camera_range_fraction: float = 0.05
    radar_sigma_r: float = 0.2
    radar_sigma_angle: float = float(np.deg2rad(1.0))
    radar_sigma_v: float = 0.3
    label_accuracy: float = 0.9
    beacon_period: float = 1.0
    beacon_loss: float = 0.05
    gnss_bias_h: float = 2.0
    gnss_bias_v: float = 3.0
    gnss_tau: float = 100.0
    gnss_white: float = 1.0
    beacon_sigma_v: float = 0.3
    rssi_sigma_db: float = float(5 / np.sqrt(10))
    path_loss_exponent: float = 2.0
    observer_gnss: bool = False

    @property
    def gnss_bias_sigma(self) -> np.ndarray:
        """(3,) [m] per-axis std of the Gauss–Markov bias (E, N, U)."""
        return np.array([self.gnss_bias_h, self.gnss_bias_h, self.gnss_bias_v])

    @property
    def gnss_white_sigma(self) -> np.ndarray:
        """(3,) [m] per-axis std of the white GNSS noise."""
        return np.full(3, self.gnss_white)

    @property
    def gnss_cov(self) -> np.ndarray:
        w = self.gnss_white**2
        return np.diag([self.gnss_bias_h**2 + w, self.gnss_bias_h**2 + w, self.gnss_bias_v**2 + w])


@dataclasses.dataclass
class SwarmEpoch:
    """One epoch: ``t`` [s], ``observer`` (as given to the mapper), ``vd_pids`` and ``vd_truth``
    (the D-ID of each VD P-ID's true UAV), ``beacons``, ``truth`` (K, 6) neighbour states and
    ``d_ids`` (K,)."""

    t: float
    observer: ObserverState
    vd_pids: list
    vd_truth: list
    beacons: list
    truth: np.ndarray
    d_ids: list


class SyntheticSwarm:
    """Random-waypoint swarm of ``config.k`` neighbours plus the observer (row 0)."""

    def __init__(self, config: SwarmConfig, rng: np.random.Generator):
        self.c, self.rng = config, rng
        n = config.k + 1
        self.draws = WaypointDraws(rng, config.box, config.v_min, config.v_max)
        self.box = self.draws.box
        self.pos = self.draws.points(n)
        self.wp = self.draws.points(n)
        self.speed = self.draws.speeds(n)
        self.vel = self._towards()
        self.d_ids = [f"10.0.0.{i}" for i in range(n)]
        self.wing = rng.choice(WINGS, n, p=WING_P).tolist()
        self.colour = rng.choice(COLOURS, n).tolist()
        self.bias = rng.normal(0, 1, (n, 3)) * self._bias_sigma()
        self.phase = rng.uniform(0, config.beacon_period, n)
        self.t = 0.0

    def _bias_sigma(self):
        return np.array([self.c.gnss_bias_h, self.c.gnss_bias_h, self.c.gnss_bias_v])

    def _towards(self):
        d = self.wp - self.pos
        n = np.linalg.norm(d, axis=1, keepdims=True)
        return d / np.maximum(n, 1e-9) * self.speed[:, None]

    def _advance(self):
        c, rng = self.c, self.rng
        self.pos = self.pos + self.vel * c.dt
        reached = np.linalg.norm(self.wp - self.pos, axis=1) < self.speed * c.dt
        if reached.any():
            k = int(reached.sum())
            self.wp[reached] = self.draws.points(k)
            self.speed[reached] = self.draws.speeds(k)
        dv = self._towards() - self.vel  # steer towards the waypoint, acceleration-limited
        n = np.linalg.norm(dv, axis=1, keepdims=True)
        self.vel = self.vel + dv * np.minimum(1.0, c.a_max * c.dt / np.maximum(n, 1e-12))
        a = np.exp(-c.dt / c.gnss_tau)
        self.bias = a * self.bias + np.sqrt(1 - a**2) * rng.normal(0, 1, self.bias.shape) \
            * self._bias_sigma()
        self.t += c.dt

    def _gnss(self, i):
        return self.pos[i] + self.bias[i] + self.rng.normal(0, self.c.gnss_white, 3)

    def step(self) -> SwarmEpoch:
        """Advance by ``dt`` and return what the observer receives at the new time."""
        c, rng = self.c, self.rng
        t_prev = self.t
        self._advance()
        t = self.t
        o_pos = self._gnss(0) if c.observer_gnss else self.pos[0].copy()
        heading = float(np.arctan2(self.vel[0, 1], self.vel[0, 0]))
        if c.observer_gnss:
            observer = ObserverState(t, o_pos, self.vel[0].copy(), heading, c.gnss_cov,
                                     c.gnss_bias_sigma, c.gnss_white_sigma)
        else:
            observer = ObserverState(t, o_pos, self.vel[0].copy(), heading)
        vd, truth = [], []
        rel = self.pos[1:] - self.pos[0]
        rng_ = np.linalg.norm(rel, axis=1)
        seen = np.flatnonzero(rng.uniform(size=c.k) < c.p_detect)
        for k in seen:
            i = k + 1
            r = rng_[k]
            th = np.arctan2(rel[k, 1], rel[k, 0])
            ph = np.arcsin(rel[k, 2] / r)
            radar = r <= c.radar_range
            sr = c.radar_sigma_r if radar else c.camera_range_fraction * r
            sa = c.radar_sigma_angle if radar else c.camera_sigma_angle
            pm = PolarMeasurement(max(r + rng.normal(0, sr), 0.0), th + rng.normal(0, sa),
                                  ph + rng.normal(0, sa), sr, sa, sa)
            vel = cov = None
            if radar:
                vel = self.vel[i] - self.vel[0] + rng.normal(0, c.radar_sigma_v, 3)
                cov = c.radar_sigma_v**2 * np.eye(3)
            vd.append(VDPID(t, polar=pm, velocity=vel, velocity_cov=cov,
                            wing_type=self._label(self.wing[i], WINGS),
                            wing_confidence=c.label_accuracy,
                            colour=self._label(self.colour[i], COLOURS),
                            colour_confidence=c.label_accuracy,
                            source="radar" if radar else "camera"))
            truth.append(self.d_ids[i])
        beacons = []
        # beacon instants in (t_prev, t]: phase + m·period
        m = np.floor((t - self.phase) / c.beacon_period)
        tb = self.phase + m * c.beacon_period
        for i in range(1, c.k + 1):
            if not (t_prev < tb[i] <= t) or rng.uniform() < c.beacon_loss:
                continue
            back = t - tb[i]  # the fix is the state at tb (straight-line back-extrapolation)
            true_p = self.pos[i] - back * self.vel[i]
            pos = true_p + self.bias[i] + rng.normal(0, c.gnss_white, 3)
            r = float(np.linalg.norm(true_p - self.pos[0]))
            s_ln = c.rssi_sigma_db * np.log(10) / (10 * c.path_loss_exponent)
            beacons.append(ADPID(self.d_ids[i], float(tb[i]), pos, c.gnss_cov,
                                 self.vel[i] + rng.normal(0, c.beacon_sigma_v, 3),
                                 c.beacon_sigma_v**2 * np.eye(3), self.wing[i], self.colour[i],
                                 r * float(np.exp(rng.normal(0, s_ln))), r * s_ln,
                                 bias_sigma=c.gnss_bias_sigma, white_sigma=c.gnss_white_sigma))
        truth_state = np.hstack([self.pos[1:], self.vel[1:]])
        return SwarmEpoch(t, observer, vd, truth, beacons, truth_state, self.d_ids[1:])

    def _label(self, true: str, classes) -> str:
        if self.rng.uniform() < self.c.label_accuracy:
            return true
        return str(self.rng.choice([x for x in classes if x != true]))
