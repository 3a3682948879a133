r"""One run of the large-scale EC study (paper §IV-B, Fig. 6): every method on the same swarm.

A run is (uavs, max_speed, run index, seed). Its swarm — the 3-D random-waypoint paths
(:class:`SampledPaths`), airframe/colour labels and the EC schedule — is drawn once; each EC
method then gets its **own simulation** of the 802.11 network on those paths (the methods'
traffic must not load each other's channel), with the same network, beacon and GNSS seeds:

- all methods: every UAV beacons at the adaptive interval
  (:class:`~testbed.swarm.beacons.BeaconService`; the beacon carries the UAV's GNSS fix,
  74-byte UDP/IPv4 broadcast);
- EC messages: in each second of ``[warmup_s, warmup_s + duration_s)``, ``ec_per_s`` = 10
  distinct random UAVs (paper) each generate one message at a uniform time in that second;
  the intended receivers are fixed at generation from the true states
  (:func:`pipeline.ec.intended_receivers`); the run goes on ``drain_s`` after the last one;
- each method's own traffic: :mod:`testbed.swarm.methods` (one strategy class per method,
  registry :data:`~testbed.swarm.methods.METHODS`) on the shared simulation
  :class:`~testbed.swarm.simulation.MethodSim` (latency, scores, mapping accuracy).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from pipeline.ec import IntendedRule
from pipeline.mapper import MapperConfig
from testbed.errors import ConfigError
from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.collector import rare_collections
from testbed.swarm.methods import (
    EC_MSDU_BYTES,
    METHODS,
    QUERY_MSDU_BYTES,
    REPLY_MSDU_BYTES,
)
from testbed.swarm.mobility import RandomWaypoint, RandomWaypointConfig
from testbed.swarm.network import NetworkConfig
from testbed.swarm.sensing import COLOURS, WING_P, WINGS, SensingConfig
from testbed.swarm.simulation import MethodSim
from testbed.swarm.trust import AUTH, apply_manoeuvres, check_targets
from testbed.trust.faults import FaultConfig, Manoeuvre

__all__ = [
    "EC_MSDU_BYTES",
    "METHODS",
    "QUERY_MSDU_BYTES",
    "REPLY_MSDU_BYTES",
    "MethodSim",
    "SampledPaths",
    "StudyConfig",
    "Swarm",
    "make_swarm",
    "run_seed",
    "run_study",
]

DPI_BIM_POSITION_GATE = 0.9999  # = MapperConfig.beacon_gate_probability (testbed.swarm.methods)


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Parameters of one run (paper §IV-B where it gives them; module docstring otherwise).

    ``uavs`` 40–140 and ``max_speed`` 20–60 m/s: the paper's sweep; ``min_speed`` 5 m/s and the
    600 × 600 × 150 m box: the paper's. ``duration_s`` 10 s of EC traffic after ``warmup_s`` 1 s
    (assumption: the mappers start empty; one beacon period at T_max fills them) and before
    ``drain_s`` 1 s (assumption: late deliveries still count). ``path_dt_s``: the paths' sample
    step (:class:`SampledPaths`). ``faults`` (:class:`testbed.trust.faults.FaultConfig`, None: none)
    and ``auth`` (``none``, ``ed25519``, ``hmac``; ``auth_shared_tag_cache``): fault injection and
    authenticated beacons (:mod:`testbed.swarm.trust`).

    ``select_probability``: a DPI sender addresses a mapped track when the probability that it
    is an intended receiver, under the track's Gaussian estimate predicted to the generation
    time, is at least this, and a feedback sender a replying neighbour when that probability
    under the reply's GNSS error (``feedback_rssi``: and its RSSI range's log-normal error) is
    (:mod:`testbed.swarm.selection`: one rule for every method); None: when the track's or
    reply's mean satisfies the rule (the paper's). Default 0.1, the Bayes decision for a miss
    costing 9 disturbances: select iff P·C_miss ≥ (1 − P)·C_dist ⇔ P ≥ 1/(1 + C_miss/C_dist).
    The ratio 9 is an ASSUMPTION: an unwarned intended receiver risks a collision, and an
    unintended one only reads a message.
    """

    uavs: int = 40
    max_speed: float = 20.0
    min_speed: float = 5.0
    box_m: tuple[float, float, float] = (600.0, 600.0, 150.0)
    duration_s: float = 10.0
    warmup_s: float = 1.0
    drain_s: float = 1.0
    ec_per_s: int = 10
    methods: tuple[str, ...] = ("broadcast", "feedback", "dpi")
    rule: IntendedRule = dataclasses.field(default_factory=IntendedRule)
    sensing: SensingConfig = dataclasses.field(default_factory=SensingConfig)
    channel: LogDistanceChannel = dataclasses.field(default_factory=LogDistanceChannel)
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    path_dt_s: float = 0.01
    confirm_hits: int = 3
    mapper: MapperConfig = dataclasses.field(
        default_factory=lambda: MapperConfig(bim_position_gate=DPI_BIM_POSITION_GATE))
    faults: FaultConfig | None = None
    auth: str = "none"
    auth_shared_tag_cache: bool = True
    select_probability: float | None = 0.1

    def __post_init__(self):
        if isinstance(self.uavs, bool) or not isinstance(self.uavs, int) or self.uavs < 2:
            raise ConfigError(f"study.uavs must be an integer >= 2, got {self.uavs!r}")
        if not self.max_speed >= self.min_speed > 0:
            raise ConfigError(f"study: need max_speed >= min_speed > 0, got {self.max_speed}, "
                              f"{self.min_speed}")
        for name in ("duration_s", "warmup_s", "drain_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"study.{name} must be >= 0 s, got {v}")
        if not self.duration_s > 0:
            raise ConfigError("study.duration_s must be > 0 s")
        if not 1 <= self.ec_per_s <= self.uavs:
            raise ConfigError(f"study.ec_per_s must be in [1, uavs], got {self.ec_per_s}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ConfigError(f"study.methods: unknown {bad}, choose from {tuple(METHODS)}")
        if not 0 < self.path_dt_s <= 0.1:
            raise ConfigError(f"study.path_dt_s must be in (0, 0.1] s, got {self.path_dt_s}")
        if self.auth not in AUTH:
            raise ConfigError(f"study.auth must be one of {', '.join(AUTH)}, got {self.auth!r}")
        if self.faults is not None:
            check_targets(self.faults, self.uavs, "study.faults")
        sp = self.select_probability
        if sp is not None and not (isinstance(sp, (int, float)) and 0 < sp < 1):
            raise ConfigError(f"study.select_probability must be None or in (0, 1), got {sp!r}")

    @property
    def end_s(self) -> float:
        return self.warmup_s + self.duration_s + self.drain_s

    def mobility(self) -> RandomWaypointConfig:
        """The run's random waypoint parameters."""
        return RandomWaypointConfig(box_m=self.box_m, v_min=self.min_speed, v_max=self.max_speed)


class SampledPaths:
    """Random-waypoint paths sampled once on a ``dt`` grid so that several simulations see the
    same paths whatever times they query (the random waypoint draws new legs as it is advanced).

    Positions are interpolated linearly between samples (exact inside a leg; at a waypoint the
    corner is cut by at most v·dt/2, ≤ 0.3 m at 60 m/s and dt = 10 ms); velocities are the
    sampled ones at the sample at or before t. Same interface as the mobility models.
    """

    def __init__(self, mobility: RandomWaypoint, end_s: float, dt: float):
        self.n, self.dt = mobility.n, dt
        k = math.ceil(end_s / dt) + 2
        self._p = np.empty((k, self.n, 3))
        self._v = np.empty((k, self.n, 3))
        for q in range(k):
            self._p[q] = mobility.positions(q * dt)
            self._v[q] = mobility.velocities(q * dt)
        self._end = (k - 1) * dt
        self._cache_t = None
        self._cache_p = None

    def _index(self, t: float) -> tuple[int, float]:
        if not 0 <= t <= self._end:
            raise ConfigError(f"paths: t={t} s outside the sampled [0, {self._end}] s")
        q = min(int(t / self.dt), self._p.shape[0] - 2)
        return q, t / self.dt - q

    def positions(self, t: float) -> np.ndarray:
        """(n, 3) positions [m] at ``t`` [s] (read-only)."""
        if t == self._cache_t:
            return self._cache_p
        q, f = self._index(t)
        p = self._p[q] + f * (self._p[q + 1] - self._p[q])
        p.setflags(write=False)
        self._cache_t, self._cache_p = t, p
        return p

    def velocities(self, t: float) -> np.ndarray:
        """(n, 3) velocities [m/s] at ``t`` [s]."""
        q, _ = self._index(t)
        return self._v[q]

    def apply_manoeuvre(self, node: int, m: Manoeuvre) -> None:
        """Add manoeuvre ``m`` (a velocity step) to node ``node``'s sampled path."""
        t = np.arange(self._p.shape[0]) * self.dt
        self._p[:, node] += m.offset(t)
        self._v[:, node] += m.active(t)[:, None] * np.asarray(m.delta_v, float)
        self._cache_t = self._cache_p = None


@dataclasses.dataclass(frozen=True)
class Swarm:
    """What every method of one run shares: paths, labels, EC schedule, seeds."""

    paths: SampledPaths
    wings: list[str]
    colours: list[str]
    schedule: list[tuple[float, int]]  # (t_generated [s], sender), time-ordered
    seeds: tuple[np.random.SeedSequence, ...]
    trust_seed: np.random.SeedSequence | None = None  # faults and keys (testbed.swarm.trust)


def make_swarm(cfg: StudyConfig, seed_seq: np.random.SeedSequence) -> Swarm:
    """Draw the run's shared swarm from ``seed_seq``."""
    s_mob, s_lab, s_ec, s_net, s_bcn, s_gnss, s_vd, s_trust = seed_seq.spawn(8)
    mob = RandomWaypoint(cfg.uavs, cfg.mobility(), np.random.default_rng(s_mob))
    paths = SampledPaths(mob, cfg.end_s, cfg.path_dt_s)
    if cfg.faults is not None:
        apply_manoeuvres(paths, cfg.faults)
    r = np.random.default_rng(s_lab)
    wings = [WINGS[i] for i in r.choice(len(WINGS), cfg.uavs, p=WING_P)]
    colours = [COLOURS[i] for i in r.integers(0, len(COLOURS), cfg.uavs)]
    r = np.random.default_rng(s_ec)
    schedule = []
    for sec in range(math.ceil(cfg.duration_s)):
        t0 = cfg.warmup_s + sec
        span = min(1.0, cfg.duration_s - sec)
        k = max(1, round(cfg.ec_per_s * span))
        senders = r.choice(cfg.uavs, k, replace=False)
        times = t0 + span * r.random(k)
        schedule += list(zip(times.tolist(), senders.tolist(), strict=True))
    schedule.sort()
    return Swarm(paths, wings, colours, schedule, (s_net, s_bcn, s_gnss, s_vd), s_trust)


def run_seed(seed: int, uavs: int, max_speed: float, run: int) -> np.random.SeedSequence:
    """The seed sequence of run ``run`` of cell (uavs, max_speed) in a sweep seeded ``seed``."""
    return np.random.SeedSequence([int(seed), int(uavs), round(max_speed * 1000), int(run)])


def run_study(cfg: StudyConfig, seed: int, run: int,
              candidates: dict | None = None) -> tuple[list[dict], dict]:
    """Run every method of ``cfg`` on run ``run`` of the sweep seeded ``seed``.

    Returns (rows, timing): one metrics row per method (with ``uavs``, ``max_speed``, ``run``,
    ``seed``; deterministic for a given seed) and the wall and CPU seconds per method
    (``{method}_s``, ``{method}_cpu_s``; not deterministic, kept apart). CPU time is the
    process's (``time.process_time``): on a shared machine it is what the run would take alone
    on one core. ``candidates``: a dict that receives, per method that logs them, its
    (message, candidate) records (:meth:`MethodSim.candidate_records`, the trade-off curves')."""
    seq = run_seed(seed, cfg.uavs, cfg.max_speed, run)
    t0, c0 = time.perf_counter(), time.process_time()
    swarm = make_swarm(cfg, seq)
    timing = {"paths_s": time.perf_counter() - t0, "paths_cpu_s": time.process_time() - c0}
    rows = []
    for m in cfg.methods:
        t0, c0 = time.perf_counter(), time.process_time()
        sim = MethodSim(cfg, swarm, m)
        with rare_collections():  # the run allocates fast and keeps much (testbed.swarm.collector)
            row = sim.run()
        if candidates is not None and (rec := sim.candidate_records()) is not None:
            candidates[m] = rec
        timing[f"{m}_s"] = time.perf_counter() - t0
        timing[f"{m}_cpu_s"] = time.process_time() - c0
        rows.append({"uavs": cfg.uavs, "max_speed": float(cfg.max_speed), "run": int(run),
                     "seed": int(seed), **row})
    timing["events"] = int(sum(r["events"] for r in rows))
    timing["wall_s"] = sum(v for k, v in timing.items() if k.endswith("_s")
                           and not k.endswith("cpu_s"))
    timing["cpu_s"] = sum(v for k, v in timing.items() if k.endswith("cpu_s"))
    return rows, timing
