r"""One run of the large-scale EC study (paper §IV-B, Fig. 6): every method on the same swarm.

A run is (uavs, max_speed, run index, seed). Its swarm — the 3-D random-waypoint paths
(:class:`SampledPaths`), airframe/colour labels and the EC schedule — is drawn once; each EC
method then gets its **own simulation** of the 802.11 network on those paths (the methods'
traffic must not load each other's channel), with the same network, beacon and GNSS seeds:

- all methods: every UAV beacons at the adaptive interval (:class:`BeaconService`; the beacon
  carries the UAV's GNSS fix, 74-byte UDP/IPv4 broadcast);
- EC messages: in each second of ``[warmup_s, warmup_s + duration_s)``, ``ec_per_s`` = 10
  distinct random UAVs (paper) each generate one message at a uniform time in that second;
  the intended receivers are fixed at generation from the true states
  (:func:`pipeline.ec.intended_receivers`); the run goes on ``drain_s`` after the last one;
- ``broadcast``: one EC broadcast; everyone who decodes it has received it;
- ``feedback``: a broadcast query; every UAV that decodes it unicasts a reply with its GNSS
  position and velocity at once; the sender decides as soon as it holds as many replies as its
  beacon table has neighbours (heard within the beacon module's 3 s neighbour timeout), or when
  the window :func:`pipeline.ec.feedback_reply_window_s` (that many replies × each reply's
  first-attempt worst case) after its query left the air has passed; it applies the intended
  rule to its own GNSS fix and the replies (extrapolated to the decision with their velocity)
  and unicasts the EC message to each chosen UAV;
- ``feedback_rssi``: the same exchange, but the sender takes each neighbour's distance from the
  reply's RSSI (log-distance inversion, σ = 5/√10 dB shadowing: the paper's "RSSI error model")
  instead of from the GNSS positions; direction and approach still come from the reports;
- ``dpi``: every UAV runs a :class:`~pipeline.mapper.DPIMapper` at the VD rate (10 Hz) on its
  VD (:mod:`testbed.swarm.sensing`) and the beacons it decoded, with its own GNSS fix as the
  observer state, its error (covariance and bias/white split of the standalone model) given
  to the mapper (without it the mapper took the own fix as exact, and BIM's position gate
  rejected true pairs whose difference held the observer's 1.5/3 m bias); at a message's
  generation the sender evaluates the rule
  ``all_of(behind(), approaching(), within(R))`` on its tracks predicted (state and
  covariance, CV model) from the last VD epoch to the generation time, relative to its own
  GNSS fix at that time (not the epoch's: the predicates must see the geometry at the moment
  the receivers are fixed), and unicasts at once to the D-IDs of those that are intended with
  probability ≥ ``StudyConfig.select_probability`` (0.1, a Bayes decision for a miss costing
  9 disturbances; None: the rule on the track's mean, the paper's); an unmapped track that
  would be selected is skipped. The mappers' BIM gates VD/AD pairs by position
  (``StudyConfig.mapper``: ``bim_position_gate`` = 0.9999, the χ²₃ probability of the
  mapper's beacon-fusion gate ``beacon_gate_probability``): without it the paper's weight
  rule gives the position feature ≈ 0 weight whenever the VD P-IDs of an epoch lie apart
  (measured: median weight 0.001, < 0.05 in 92 % of BIM runs with ≥ 2 VD P-IDs, 40 UAVs), so
  a false alarm's track took the D-ID of a UAV 60–140 m away (cost 1.4–2, below the gate of
  50) and ≈ 90 % of DPI's disturbances were such tracks (:mod:`testbed.experiments.swarm_diagnose`).
  A track's birth velocity prior has σ = ``max_speed`` / 2 per axis (the
  :class:`~pipeline.mapper.Initiator`'s documented rule, "about half the swarm's top speed";
  its default 10 m/s is that rule for the 20 m/s synthetic swarm): with 10 m/s at 60 m/s the
  second detection of a fast neighbour fell outside the association gate (a new track) and
  its unmeasured velocity kept BIM from mapping it (mapping accuracy 0.87 → 0.96, 40 UAVs,
  60 m/s, diagnose run).
  ``dpi_fallback`` instead adds one EC broadcast
  when there is an unmapped track that satisfies the rule.
  ``dpi_confirmed`` selects only confirmed tracks, those with at least ``confirm_hits`` = 3 VD
  updates (the usual M-of-N track confirmation before a track is acted on; assumption: 3
  detections = 0.3 s at 10 Hz): a tentative track born from a false alarm may have been handed
  a far UAV's D-ID by BIM in its first epochs.
- ``dpi_ad``: ``dpi`` plus the AD-only neighbours: the D-IDs in the sender's AD table that no
  track holds (neighbours its VD does not see — above the cameras' elevation band, beyond the
  radar — or has not mapped), chosen by the same rule applied to their latest beacon
  (younger than ``ad_max_age``) extrapolated to the generation time: with
  ``select_probability``, when P(intended) under the beacon's Gaussian reaches it
  (:meth:`MethodSim.ad_candidates`: the neighbour's whole GNSS error and the sender's own
  bias, predicted with the tracks' CV model), as for a track. It uses only what the mapper
  already holds (no exchange); an AD-only neighbour's GNSS error is not reduced by VD.

Message sizes: EC message 264-byte MSDU (assumption: DESIGN.md's 802.11a example frame; the
paper gives none), query 28 + 20 bytes (UDP/IPv4 + sender id, position, sequence), reply
28 + 46 bytes (a beacon-sized fix). Latency = generation → first reception by an intended UAV.
Scores: :class:`pipeline.ec.ECCounts`. Mapping accuracy (dpi): share of VD-updated tracks of
real UAVs (after warm-up) that carry the right D-ID; precision: the same among mapped tracks.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from pipeline.ec import (
    ECCounts,
    IntendedRule,
    feedback_reply_window_s,
    intended_mask,
    intended_probability,
    intended_receivers,
)
from pipeline.kalman import ConstantVelocity, predict
from pipeline.mapper import (
    DPIMapper,
    Initiator,
    MapperConfig,
    all_of,
    approaching,
    behind,
    within,
)
from pipeline.pids import ObserverState
from testbed.errors import ConfigError
from testbed.sensing.radio import LogDistanceChannel
from testbed.swarm.beacons import UDP_IPV4_HEADER_BYTES, BeaconService
from testbed.swarm.mobility import RandomWaypoint, RandomWaypointConfig
from testbed.swarm.network import BROADCAST, Delivery, Network, NetworkConfig
from testbed.swarm.sensing import (
    COLOURS,
    WING_P,
    WINGS,
    BeaconInbox,
    GnssBeacon,
    SensingConfig,
    SwarmGnss,
    VDSensing,
    d_id,
    node_of,
)
from testbed.swarm.timing import SECOND, ack_rate
from testbed.swarm.trust import AUTH, SwarmTrust, apply_manoeuvres, beacon_msdu_bytes, check_targets
from testbed.trust.faults import FaultConfig, Manoeuvre

METHODS = ("broadcast", "feedback", "feedback_rssi", "dpi", "dpi_confirmed", "dpi_fallback",
           "dpi_ad")
EC_MSDU_BYTES = 264
QUERY_MSDU_BYTES = UDP_IPV4_HEADER_BYTES + 20
REPLY_MSDU_BYTES = UDP_IPV4_HEADER_BYTES + 46
DPI_BIM_POSITION_GATE = 0.9999  # = MapperConfig.beacon_gate_probability (module docstring)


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
    time, is at least this (:func:`pipeline.ec.intended_probability`); None: when the track's
    mean satisfies the rule (the paper's). Default 0.1, the Bayes decision for a miss costing 9
    disturbances: select iff P·C_miss ≥ (1 − P)·C_dist ⇔ P ≥ 1/(1 + C_miss/C_dist). The ratio 9
    is an ASSUMPTION: an unwarned intended receiver risks a collision, and an unintended one
    only reads a message.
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
            raise ConfigError(f"study.methods: unknown {bad}, choose from {METHODS}")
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


class MethodSim:
    """One method's network simulation on a run's swarm (module docstring)."""

    def __init__(self, cfg: StudyConfig, swarm: Swarm, method: str, probe=None):
        self.cfg, self.swarm, self.method = cfg, swarm, method
        # optional observer of the dpi path (testbed.experiments.swarm_diagnose.Probe): on_tracks
        # after every
        # mapper step, on_select after every dpi selection; it never changes the simulation
        self.probe = probe
        n = cfg.uavs
        s_net, s_bcn, s_gnss, s_vd = (np.random.SeedSequence(s.entropy, spawn_key=s.spawn_key)
                                      for s in swarm.seeds)
        self.paths = swarm.paths
        self.net = Network(n, self.paths, cfg.channel, np.random.default_rng(s_net), cfg.network,
                           keep_packets=False)
        self.gnss = SwarmGnss(n, cfg.sensing.gnss, np.random.default_rng(s_gnss))
        self.beacons = BeaconService(self.net, np.random.default_rng(s_bcn),
                                     size_bytes=beacon_msdu_bytes(cfg.auth),
                                     payload_fn=self._beacon_payload)
        self.trust = None
        if cfg.faults is not None or cfg.auth != "none":
            ts = swarm.trust_seed  # a hand-built Swarm without one: a child key of its first
            if ts is None:
                ts = np.random.SeedSequence(swarm.seeds[0].entropy,
                                            spawn_key=(*swarm.seeds[0].spawn_key, 2**31))
            self.trust = SwarmTrust(n, cfg.faults, cfg.auth, self.gnss, swarm.wings,
                                    swarm.colours,
                                    np.random.SeedSequence(ts.entropy, spawn_key=ts.spawn_key),
                                    method.startswith("dpi"), cfg.auth_shared_tag_cache,
                                    cfg.sensing.gate_m)
        self.vd_rng = np.random.default_rng(s_vd)
        self.received: list[dict[int, float]] = []
        self.intended: list[np.ndarray] = []
        self.t_gen: list[float] = []
        self.stats = {"replies": 0, "reply_window_ms": [], "fallback_broadcasts": 0,
                      "late_replies": 0, "timeouts": 0, "decision_ms": [],
                      "unmapped_skipped": 0, "map_total": 0, "map_correct": 0,
                      "map_assigned": 0, "mapper_steps": 0, "vd_detections": 0}
        self.net.add_receiver(self._on_delivery)
        self._pending: dict[int, dict] = {}
        if method.startswith("dpi"):
            self.inbox = BeaconInbox(n, self.gnss, cfg.channel, swarm.wings, swarm.colours,
                                     cfg.sensing.gate_m)
            self.sensing = VDSensing(cfg.sensing, swarm.wings, swarm.colours)
            birth = Initiator(sigma_v0=cfg.max_speed / 2)  # the Initiator's documented rule
            self._cv = ConstantVelocity(cfg.mapper.sigma_a)
            # the tracks live in the frame of the sender's earlier fixes: its fresh fix at
            # the message adds the fix's unshared error to the relative state
            self._sender_cov = self.gnss.fresh_state_cov
            # a beacon is not in that frame: the whole of the sender's fix error enters, its
            # bias through the candidate (the rule reads only p_j − p_s), the rest as above
            self._sender_bias_cov = np.diag(self.gnss.model.bias_sigma ** 2)
            self.mappers = [DPIMapper(cfg.mapper, initiator=birth) for _ in range(n)]
            r = cfg.rule.radius_m
            self.predicate = all_of(behind(cfg.rule.half_angle_rad), approaching(), within(r))
            if method == "dpi_confirmed":
                self.predicate = all_of(self.predicate,
                                        lambda tr, o, h=cfg.confirm_hits: tr.hits >= h)
            period = round(SECOND / cfg.sensing.vd_rate_hz)
            for k in range(int(cfg.end_s * SECOND // period) + 1):
                self.net.call_at(k * period, self._vd_tick)
        t = cfg.network.timing
        rate = cfg.network.rate_mbps
        self.reply_worst_s = (t.difs_ns + t.cw_min * t.slot_ns
                              + t.data_airtime_ns(REPLY_MSDU_BYTES, rate) + t.sifs_ns
                              + t.ack_airtime_ns(ack_rate(rate))) / SECOND
        for k, (tg, s) in enumerate(swarm.schedule):
            self.net.call_at(round(tg * SECOND), self._generate, k, s)

    # -- beacons and VD -----------------------------------------------------------------------
    def _beacon_payload(self, node, seq, t_s, position, velocity):
        p, v = self.gnss.fix([node], t_s, position, velocity)
        b = GnssBeacon(node, seq, t_s, p[0], v[0])
        return b if self.trust is None else self.trust.outgoing(b)

    def _vd_tick(self, now: int) -> None:
        t = now / SECOND
        P, V = self.paths.positions(t), self.paths.velocities(t)
        det = self.sensing.sense(t, P, V, self.vd_rng)
        own_p, own_v = self.gnss.fix(np.arange(self.cfg.uavs), t, P, V)
        own_cov = self.gnss.position_cov  # the fix's own error: the mapper must know it
        scoring = t >= self.cfg.warmup_s
        st = self.stats
        for i, mapper in enumerate(self.mappers):
            if self.trust is not None:
                det.pids[i], det.truth[i] = self.trust.vd(t, det.pids[i], det.truth[i])
            vd = det.pids[i]
            ad = self.inbox.take(i, own_p[i])
            if self.trust is not None:
                ad = self.trust.ad(t, ad)
            if not vd and not ad and not mapper.tracks:
                continue
            heading = float(np.arctan2(own_v[i, 1], own_v[i, 0]))
            obs = ObserverState(t, own_p[i], own_v[i], heading, own_cov,
                                self.gnss.model.bias_sigma, self.gnss.model.white_sigma)
            tracks = mapper.step(t, obs, vd, ad)
            if self.probe is not None:
                self.probe.on_tracks(t, i, tracks, det.truth[i])
            st["mapper_steps"] += 1
            st["vd_detections"] += len(vd)
            if scoring:
                truth = det.truth[i]
                for tr in tracks:
                    if tr.vd_index is None or truth[tr.vd_index] < 0:
                        continue
                    st["map_total"] += 1
                    st["map_assigned"] += tr.d_id is not None
                    st["map_correct"] += tr.d_id == d_id(truth[tr.vd_index])

    # -- EC -----------------------------------------------------------------------------------
    def _generate(self, now: int, k: int, s: int) -> None:
        t = now / SECOND
        P, V = self.paths.positions(t), self.paths.velocities(t)
        self.intended.append(intended_receivers(s, P, V, self.cfg.rule))
        self.received.append({})
        self.t_gen.append(t)
        net = self.net
        if self.method == "broadcast":
            net.send(s, BROADCAST, EC_MSDU_BYTES, payload=k, kind="ec")
        elif self.method.startswith("feedback"):
            fresh = self.beacons.heard_t[s] >= t - self.beacons.cfg.neighbour_timeout_s
            n_exp = int(fresh.sum())
            self._pending[k] = {"s": s, "n_exp": n_exp, "replies": [], "done": False, "t": t}
            net.send(s, BROADCAST, QUERY_MSDU_BYTES, payload=k, kind="ec_query",
                     on_done=lambda pkt, k=k: self._query_done(pkt, k))
        else:
            mapper = self.mappers[s]
            obs, view = self._dpi_view(s, t, mapper)
            sd = mapper.spoof_detector
            sel = self._selected(view, obs)
            chosen = [tr.d_id for tr, ok in zip(view, sel, strict=True) if ok
                      and tr.d_id is not None and (sd is None or not sd.is_flagged(tr.d_id))]
            if self.method == "dpi_ad":
                chosen += self._ad_only(mapper, obs, t)
            for d in chosen:
                net.send(s, node_of(d), EC_MSDU_BYTES, payload=k, kind="ec")
            unmapped = [tr for tr, ok in zip(view, sel, strict=True) if ok and tr.d_id is None]
            if self.probe is not None:
                self.probe.on_select(k, s, t, mapper, chosen,
                                     bool(unmapped) and self.method == "dpi_fallback", obs, view)
            if unmapped:
                if self.method == "dpi_fallback":
                    self.stats["fallback_broadcasts"] += 1
                    net.send(s, BROADCAST, EC_MSDU_BYTES, payload=k, kind="ec")
                else:
                    self.stats["unmapped_skipped"] += len(unmapped)

    def _dpi_view(self, s: int, t: float, mapper: DPIMapper):
        """Sender ``s``'s view at generation time ``t`` [s] (module docstring): its own GNSS fix
        at ``t`` as the observer state and its tracks predicted with their velocity from the
        last VD epoch (up to one VD period earlier) to ``t``."""
        p, v = self.gnss.fix([s], t, self.paths.positions(t)[s], self.paths.velocities(t)[s])
        obs = ObserverState(t, p[0], v[0], float(np.arctan2(v[0, 1], v[0, 0])))
        tracks = mapper.tracks
        if not tracks:
            return obs, []
        dt = np.array([t - tr.t for tr in tracks])
        x, P = predict(np.array([tr.x for tr in tracks]), np.array([tr.P for tr in tracks]),
                       np.maximum(dt, 0.0), self._cv)
        view = [tr._replace(t=t, x=x[j], P=P[j]) for j, tr in enumerate(tracks)]
        return obs, view

    def _selected(self, view, obs: ObserverState) -> list[bool]:
        """Which tracks of ``view`` the sender addresses (:attr:`StudyConfig
        .select_probability`; ``dpi_confirmed`` also needs ``confirm_hits`` VD updates)."""
        p = self.cfg.select_probability
        if p is None or not view:
            return [bool(self.predicate(tr, obs)) for tr in view]
        prob = intended_probability(obs.position, obs.velocity, np.array([tr.x for tr in view]),
                                    np.array([tr.P for tr in view]), self.cfg.rule,
                                    sender_cov=self._sender_cov)
        ok = prob >= p
        if self.method == "dpi_confirmed":
            ok &= np.array([tr.hits >= self.cfg.confirm_hits for tr in view])
        return ok.tolist()

    def _ad_only(self, mapper: DPIMapper, obs: ObserverState, t: float) -> list[str]:
        """``dpi_ad``: D-IDs of the AD P-IDs no track holds (younger than ``ad_max_age``, with
        a velocity, not flagged) whose beacon state, extrapolated to ``t``, satisfies the rule
        relative to ``obs``: by the tracks' rule (:meth:`_selected`), with P(intended) under
        :meth:`ad_candidates`' Gaussian when ``select_probability`` is set."""
        held = {tr.d_id for tr in mapper.tracks if tr.d_id is not None}
        sd = mapper.spoof_detector
        live = [b for d, b in mapper.ad.items() if d not in held and b.velocity is not None
                and t - b.t <= mapper.config.ad_max_age
                and (sd is None or not sd.is_flagged(d))]
        if not live:
            return []
        x, P = self.ad_candidates(live, t)
        p = self.cfg.select_probability
        if p is None:
            mask = intended_mask(obs.position, obs.velocity, x[:, :3], x[:, 3:], self.cfg.rule)
        else:
            mask = intended_probability(obs.position, obs.velocity, x, P, self.cfg.rule,
                                        sender_cov=self._sender_cov) >= p
        return [b.d_id for b, m in zip(live, mask, strict=True) if m]

    def ad_candidates(self, beacons, t: float) -> tuple[np.ndarray, np.ndarray]:
        """States (k, 6) and covariances (k, 6, 6) [m, m/s] at ``t`` [s] of the neighbours
        that only ``beacons`` (ADPIDs with a velocity) report, as error of the relative state
        against this sender's fix at ``t`` less its fresh part (``sender_cov``): the beacon's
        fix (its sender's whole GNSS error, ``position_cov`` and ``velocity_cov``) plus this
        sender's own GNSS bias (the beacon is not in the frame of its earlier fixes, as the
        tracks are), predicted to ``t`` with the tracks' CV model (white acceleration
        ``sigma_a``)."""
        x0 = np.array([np.r_[b.position, b.velocity] for b in beacons], float)
        P0 = np.zeros((len(beacons), 6, 6))
        P0[:, :3, :3] = np.array([b.position_cov for b in beacons]) + self._sender_bias_cov
        P0[:, 3:, 3:] = np.array([b.velocity_cov for b in beacons])
        dt = np.maximum(t - np.array([b.t for b in beacons], float), 0.0)
        return predict(x0, P0, dt, self._cv)

    def _query_done(self, pkt, k: int) -> None:
        p = self._pending[k]
        if pkt.status != "sent":
            self._decide(self.net.now_ns, k)
            return
        window = feedback_reply_window_s(p["n_exp"], self.reply_worst_s)
        self.stats["reply_window_ms"].append(1000 * window)
        self.net.call_in(window, self._decide, k, True)

    def _decide(self, now: int, k: int, timeout: bool = False) -> None:
        p = self._pending[k]
        if p["done"]:
            return
        p["done"] = True
        s, t = p["s"], now / SECOND
        self.stats["timeouts"] += timeout
        self.stats["decision_ms"].append(1000 * (t - p["t"]))
        own_p, own_v = self.gnss.fix([s], t, self.paths.positions(t)[s],
                                     self.paths.velocities(t)[s])
        if not p["replies"]:
            return
        ids = np.array([r[0] for r in p["replies"]])
        tr = np.array([r[1] for r in p["replies"]])
        pos = np.array([r[2] for r in p["replies"]]) + \
            (t - tr)[:, None] * np.array([r[3] for r in p["replies"]])
        vel = np.array([r[3] for r in p["replies"]])
        dist = None
        if self.method == "feedback_rssi":
            dist = self.cfg.channel.range_from_rssi(np.array([r[4] for r in p["replies"]]))
        chosen = ids[intended_mask(own_p[0], own_v[0], pos, vel, self.cfg.rule, dist)]
        for j in chosen.tolist():
            self.net.send(s, int(j), EC_MSDU_BYTES, payload=k, kind="ec")

    def _on_delivery(self, d: Delivery) -> None:
        kind = d.packet.kind
        if kind == "beacon":
            if self.method.startswith("dpi"):
                rx, rssi, b = d.receivers, d.rssi_dbm, d.packet.payload
                if self.trust is not None:
                    rx, rssi, b = self.trust.incoming(d.t_s, rx, rssi, b,
                                                      self.paths.positions(d.t_s))
                if b is not None:
                    self.inbox.on_beacon(rx, rssi, b)
        elif kind == "ec":
            got = self.received[d.packet.payload]
            for r in d.receivers.tolist():
                got.setdefault(r, d.t_s)
        elif kind == "ec_query":
            k, s, t = d.packet.payload, d.packet.src, d.t_s
            rx = d.receivers
            pos, vel = self.gnss.fix(rx, t, self.paths.positions(t)[rx],
                                     self.paths.velocities(t)[rx])
            for q, r in enumerate(rx.tolist()):
                self.net.send(r, s, REPLY_MSDU_BYTES, payload=(k, r, t, pos[q], vel[q]),
                              kind="ec_reply")
        elif kind == "ec_reply":
            k, r, t, pos, vel = d.packet.payload
            p = self._pending[k]
            self.stats["replies"] += 1
            if p["done"]:
                self.stats["late_replies"] += 1
                return
            p["replies"].append((r, t, pos, vel, float(d.rssi_dbm[0])))
            if len(p["replies"]) >= p["n_exp"]:
                self._decide(d.t_ns, k)

    # -- run ----------------------------------------------------------------------------------
    def run(self) -> dict:
        """Simulate to ``cfg.end_s`` and return this method's metrics row (no wall times)."""
        self.net.run(self.cfg.end_s)
        c = ECCounts()
        for want, got, tg in zip(self.intended, self.received, self.t_gen, strict=True):
            c.add(want, got, tg)
        lat = np.array(c.latencies_s) * 1000
        st = self.stats
        nc = self.net.counters
        row = {
            "method": self.method, "messages": c.messages, "ri": c.ri, "ru": c.ru, "ni": c.ni,
            "hit_rate": c.hit_rate, "disturbance_rate": c.disturbance_rate,
            "latency_mean_ms": float(lat.mean()) if lat.size else float("nan"),
            "latency_p90_ms": float(np.percentile(lat, 90)) if lat.size else float("nan"),
            "latency_n": int(lat.size),
            "intended_per_message": float(np.mean([w.size for w in self.intended])),
            "beacons_sent": self.beacons.sent, "data_frames": nc.data_frames,
            "dropped_queue": nc.dropped_queue, "dropped_retry": nc.dropped_retry,
            "events": nc.events,
            "mapping_accuracy": (st["map_correct"] / st["map_total"]
                                 if st["map_total"] else float("nan")),
            "mapping_precision": (st["map_correct"] / st["map_assigned"]
                                  if st["map_assigned"] else float("nan")),
            "feedback_window_ms": (float(np.mean(st["reply_window_ms"]))
                                   if st["reply_window_ms"] else float("nan")),
            "feedback_replies": st["replies"],
            "feedback_late_replies": st["late_replies"],
            "feedback_timeouts": st["timeouts"],
            "feedback_decision_ms": (float(np.mean(st["decision_ms"]))
                                     if st["decision_ms"] else float("nan")),
            "fallback_broadcasts": st["fallback_broadcasts"],
            "unmapped_skipped": st["unmapped_skipped"],
        }
        if self.trust is not None:
            row.update(self.trust.row())
        return row


def run_study(cfg: StudyConfig, seed: int, run: int) -> tuple[list[dict], dict]:
    """Run every method of ``cfg`` on run ``run`` of the sweep seeded ``seed``.

    Returns (rows, timing): one metrics row per method (with ``uavs``, ``max_speed``, ``run``,
    ``seed``; deterministic for a given seed) and the wall and CPU seconds per method
    (``{method}_s``, ``{method}_cpu_s``; not deterministic, kept apart). CPU time is the
    process's (``time.process_time``): on a shared machine it is what the run would take alone
    on one core."""
    seq = run_seed(seed, cfg.uavs, cfg.max_speed, run)
    t0, c0 = time.perf_counter(), time.process_time()
    swarm = make_swarm(cfg, seq)
    timing = {"paths_s": time.perf_counter() - t0, "paths_cpu_s": time.process_time() - c0}
    rows = []
    for m in cfg.methods:
        t0, c0 = time.perf_counter(), time.process_time()
        row = MethodSim(cfg, swarm, m).run()
        timing[f"{m}_s"] = time.perf_counter() - t0
        timing[f"{m}_cpu_s"] = time.process_time() - c0
        rows.append({"uavs": cfg.uavs, "max_speed": float(cfg.max_speed), "run": int(run),
                     "seed": int(seed), **row})
    timing["events"] = int(sum(r["events"] for r in rows))
    timing["wall_s"] = sum(v for k, v in timing.items() if k.endswith("_s")
                           and not k.endswith("cpu_s"))
    timing["cpu_s"] = sum(v for k, v in timing.items() if k.endswith("cpu_s"))
    return rows, timing
