r"""Attack scenarios on the synthetic swarm (feature level) and their scoring.

:class:`AttackedSwarm` wraps :class:`~testbed.experiments.synthetic_swarm.SyntheticSwarm`: the
observer's VD is
cut at ``vd_range`` (a sensor reach; the synthetic swarm itself sees everything) and, from
``start`` on, one attacker acts on the beacon stream:

- ``ghost``: beacons of a D-ID no vehicle owns (``attacker_d_id``), claiming a position
  ``ghost_range`` from the observer and at least ``ghost_min_separation`` from every vehicle,
  moving with the observer's velocity (so it stays in view), 1 Hz with the swarm's loss.
- ``liar``: the neighbour nearest the observer reports its GNSS fix plus a constant offset
  ``offset_sigma · L u`` (``L`` the Cholesky factor of the reported GNSS covariance, ``u`` a
  random unit vector): an offset of ``offset_sigma`` in the Mahalanobis metric of its own
  covariance ("k σ").
- ``replay``: a third party records the nearest neighbour's beacons and re-broadcasts each
  ``replay_delay`` seconds later; with ``replay_restamp`` the time stamp is rewritten to the
  re-broadcast time (possible only without authentication, :mod:`testbed.trust.auth`
  rejects it), without it the original stamp stays (the mapper drops it as stale).
- ``thief``: the second-nearest neighbour sends its beacons (its own position) under the
  nearest neighbour's D-ID instead of its own.

:func:`run_trial` flies one trial through two mappers on the same inputs — with a
:class:`~pipeline.spoofing.SpoofDetector` and without — and sends an EC every epoch to
``select(within(ec_range))``; :func:`summarise` aggregates trials. Time to detection is counted
from the first attack beacon the observer accepted while the attack's claimed position was in
view (inside ``vd_range``); an EC "reaches the attacker" when it is addressed to an attacked
D-ID (the ghost's, the liar's, or the D-ID a thief or replayer also answers to), counted from
the first attack beacon the observer accepted (before it the attacker has claimed nothing).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.errors import InputError
from pipeline.mapper import DPIMapper, within
from pipeline.pids import ADPID
from pipeline.spoofing import SpoofConfig, SpoofDetector, synthetic_visibility
from testbed.experiments.synthetic_swarm import SwarmConfig, SwarmEpoch, SyntheticSwarm

SCENARIOS = ("ghost", "liar", "replay", "thief", "none")


def attack_swarm_config() -> SwarmConfig:
    """The attack study's swarm: 20 neighbours in 200 × 200 × 80 m (denser than the paper's
    box so that most neighbours are in view of a 120 m VD; an assumption of this study)."""
    return SwarmConfig(k=20, box=(200.0, 200.0, 80.0))


@dataclasses.dataclass(frozen=True)
class AttackConfig:
    """One attack trial. ``scenario`` in :data:`SCENARIOS`; times [s]: ``start`` of the attack,
    ``duration`` of the trial; ``offset_sigma`` (liar, Mahalanobis units);
    ``replay_delay`` [s] (4.5 s: not a multiple of the 1 s beacon period, so a re-stamped fix
    does not collide with the genuine one of the same instant), ``replay_restamp``;
    ``ghost_range`` [m] (min, max) from the observer,
    ``ghost_min_separation`` [m]; ``vd_range`` [m] (VD reach, an assumption: the camera bins of
    :mod:`testbed.swarm.sensing` end at 80 m; 120 m stands for a zoom camera); ``ec_range`` [m]
    of the EC predicate; ``swarm`` (:func:`attack_swarm_config`); ``spoof``: detector thresholds.
    """

    scenario: str = "ghost"
    start: float = 5.0
    duration: float = 15.0
    offset_sigma: float = 3.0
    replay_delay: float = 4.5
    replay_restamp: bool = True
    ghost_range: tuple[float, float] = (20.0, 80.0)
    ghost_min_separation: float = 30.0
    vd_range: float = 120.0
    ec_range: float = 120.0
    attacker_d_id: str = "10.0.0.250"
    swarm: SwarmConfig = dataclasses.field(default_factory=attack_swarm_config)
    spoof: SpoofConfig = dataclasses.field(default_factory=SpoofConfig)

    def __post_init__(self):
        if self.scenario not in SCENARIOS:
            raise InputError(f"scenario: one of {', '.join(SCENARIOS)}, not {self.scenario!r}")
        if not 0 <= self.start < self.duration:
            raise InputError("attack: need 0 <= start < duration")
        if not (self.offset_sigma >= 0 and self.replay_delay > 0 and self.vd_range > 0
                and self.ec_range > 0):
            raise InputError("attack: offset_sigma >= 0, replay_delay, vd_range, ec_range > 0")
        lo, hi = self.ghost_range
        if not 0 < lo < hi:
            raise InputError(f"ghost_range: need 0 < min < max, got {self.ghost_range}")


@dataclasses.dataclass
class AttackEpoch:
    """A :class:`~testbed.experiments.synthetic_swarm.SwarmEpoch` as the attacked observer receives
    it, with
    ``attack_d_ids`` (attacked D-IDs, empty before ``start``), ``attack_beacons`` (the beacons
    of this epoch sent by the attacker) and ``attack_in_view`` (the attacker's claim within
    ``vd_range``)."""

    epoch: SwarmEpoch
    attack_d_ids: frozenset
    attack_beacons: list
    attack_in_view: bool


class AttackedSwarm:
    """A synthetic swarm with one attacker (module docstring). Seeded by ``rng``."""

    def __init__(self, config: AttackConfig, rng: np.random.Generator):
        self.c, self.rng = config, rng
        self.swarm = SyntheticSwarm(config.swarm, rng)
        self.victim: int | None = None  # swarm row (1..K)
        self.thief: int | None = None
        self.ghost: np.ndarray | None = None
        self.offset = np.zeros(3)
        self.recorded: list[ADPID] = []
        self.ghost_phase = float(rng.uniform(0, config.swarm.beacon_period))

    def _nearest(self, n: int) -> list[int]:
        d = np.linalg.norm(self.swarm.pos[1:] - self.swarm.pos[0], axis=1)
        return [int(i) + 1 for i in np.argsort(d)[:n]]

    def _begin(self) -> None:
        c, rng, sw = self.c, self.rng, self.swarm
        if c.scenario == "ghost":
            for _ in range(1000):
                u = rng.normal(size=3)
                u[2] *= 0.3  # stay near the observer's height band
                p = sw.pos[0] + u / np.linalg.norm(u) * rng.uniform(*c.ghost_range)
                if np.linalg.norm(sw.pos[1:] - p, axis=1).min() >= c.ghost_min_separation:
                    break
            self.ghost = p
        elif c.scenario == "liar":
            self.victim = self._nearest(1)[0]
            u = rng.normal(size=3)
            self.offset = c.offset_sigma * np.linalg.cholesky(c.swarm.gnss_cov) @ (
                u / np.linalg.norm(u))
        elif c.scenario in ("replay", "thief"):
            self.victim, self.thief = self._nearest(2)

    def step(self) -> AttackEpoch:
        c, sw, rng = self.c, self.swarm, self.rng
        t_prev = sw.t
        ep = sw.step()
        rel = ep.truth[:, :3] - sw.pos[0]
        seen = np.linalg.norm(rel, axis=1) <= c.vd_range
        keep = [i for i, d in enumerate(ep.vd_truth) if seen[ep.d_ids.index(d)]]
        ep.vd_pids = [ep.vd_pids[i] for i in keep]
        ep.vd_truth = [ep.vd_truth[i] for i in keep]
        if c.scenario == "replay":  # the replayer records everything it hears
            self.recorded = [b for b in self.recorded if b.t + c.replay_delay > t_prev]
            self.recorded.extend(ep.beacons)
        active = ep.t >= c.start and c.scenario != "none"
        if active and self.victim is None and self.ghost is None:
            self._begin()
        attack, ids, claim = [], frozenset(), None
        if active:
            attack, ids, claim = self._attack(ep, t_prev)
        in_view = claim is not None and bool(np.linalg.norm(claim - sw.pos[0]) <= c.vd_range)
        rng.shuffle(ep.beacons)  # arrival order is not the send order
        return AttackEpoch(ep, ids, attack, in_view)

    def _attack(self, ep: SwarmEpoch, t_prev: float):
        c, sw, rng = self.c, self.swarm, self.rng
        sc = c.swarm
        if c.scenario == "ghost":
            self.ghost = self.ghost + sw.vel[0] * sc.dt
            out = []
            m = np.floor((ep.t - self.ghost_phase) / sc.beacon_period)
            tb = self.ghost_phase + m * sc.beacon_period
            if t_prev < tb <= ep.t and rng.uniform() >= sc.beacon_loss:
                p = self.ghost - (ep.t - tb) * sw.vel[0]
                out.append(ADPID(c.attacker_d_id, float(tb), p, sc.gnss_cov, sw.vel[0].copy(),
                                 sc.beacon_sigma_v**2 * np.eye(3), "quad", "black"))
            ep.beacons.extend(out)
            return out, frozenset([c.attacker_d_id]), self.ghost.copy()
        vid = sw.d_ids[self.victim]
        if c.scenario == "liar":
            out = []
            for k, b in enumerate(ep.beacons):
                if b.d_id == vid:
                    ep.beacons[k] = dataclasses.replace(b, position=b.position + self.offset)
                    out.append(ep.beacons[k])
            return out, frozenset([vid]), sw.pos[self.victim] + self.offset
        if c.scenario == "thief":
            tid = sw.d_ids[self.thief]
            out = []
            for k, b in enumerate(ep.beacons):
                if b.d_id == tid:
                    ep.beacons[k] = dataclasses.replace(b, d_id=vid)
                    out.append(ep.beacons[k])
            return out, frozenset([vid]), sw.pos[self.thief].copy()
        # replay: re-broadcast what was recorded replay_delay ago
        due = [b for b in self.recorded
               if b.d_id == vid and t_prev < b.t + c.replay_delay <= ep.t]
        out = []
        for b in due:
            if rng.uniform() < sc.beacon_loss:
                continue
            out.append(dataclasses.replace(b, t=b.t + c.replay_delay) if c.replay_restamp
                       else b)
        ep.beacons.extend(out)
        old = sw.pos[self.victim] - c.replay_delay * sw.vel[self.victim]
        return out, frozenset([vid]), old


def run_trial(config: AttackConfig, seed: int) -> dict:
    """One trial (``config.duration`` seconds at the swarm's epoch). Returns ``detected``,
    ``time_to_detection`` [s] (nan if not detected), ``in_view`` (the attack was in view when
    its first beacon was accepted), ``false_alarms`` (flags raised on honest D-IDs),
    ``honest_vehicle_s`` (honest D-IDs held fresh in the AD table × dt), ``honest_in_view_s``
    (honest neighbours within ``vd_range`` × dt), EC counts to attacked D-IDs with the detector
    (``ec_to_attacker_before``, ``ec_to_attacker_after`` its first flag) and without
    (``ec_to_attacker_undefended``), ``ec_total``, and the detector's rule counters."""
    rng = np.random.default_rng(seed)
    att = AttackedSwarm(config, rng)
    sd = SpoofDetector(synthetic_visibility(config.swarm, config.vd_range), config.spoof)
    defended, plain = DPIMapper(spoof_detector=sd), DPIMapper()
    pred = within(config.ec_range)
    dt = config.swarm.dt
    first_beacon = first_flag = None
    in_view = False
    fa = honest_s = honest_view_s = 0.0
    ec_before = ec_after = ec_plain = ec_total = 0
    raised = 0
    for _ in range(round(config.duration / dt)):
        ae = att.step()
        ep = ae.epoch
        held = {b.d_id: defended.ad[b.d_id].t for b in ae.attack_beacons if b.d_id in defended.ad}
        defended.step(ep.t, ep.observer, ep.vd_pids, ep.beacons)
        plain.step(ep.t, ep.observer, ep.vd_pids, ep.beacons)
        ids = ae.attack_d_ids
        if ae.attack_beacons and first_beacon is None and any(  # accepted: newer than held
                b.t > held.get(b.d_id, -np.inf) for b in ae.attack_beacons):
            first_beacon, in_view = ep.t, ae.attack_in_view
        if first_flag is None and first_beacon is not None and any(
                sd.is_flagged(d) for d in ids):
            first_flag = ep.t
        for _t, d, _rule, what in sd.history[raised:]:
            if what == "raised" and d not in ids and d != config.attacker_d_id:
                fa += 1
        raised = len(sd.history)
        honest = [d for d, b in defended.ad.items()
                  if d not in ids and ep.t - b.t <= defended.config.ad_max_age]
        honest_s += len(honest) * dt
        rel = np.linalg.norm(ep.truth[:, :3] - ep.observer.position, axis=1)
        honest_view_s += sum(1 for d, r in zip(ep.d_ids, rel, strict=True)
                             if r <= config.vd_range and d not in ids) * dt
        sel = defended.select(pred)
        ec_total += len(sel)
        hit = sum(d in ids for d in sel) if first_beacon is not None else 0
        if first_flag is None:
            ec_before += hit
        else:
            ec_after += hit
        if first_beacon is not None:
            ec_plain += sum(d in ids for d in plain.select(pred))
    ttd = float(first_flag - first_beacon) if first_flag is not None else float("nan")
    return {"seed": seed, "detected": first_flag is not None, "time_to_detection": ttd,
            "in_view": in_view, "attack_beacon_accepted": first_beacon is not None,
            "false_alarms": fa, "honest_vehicle_s": honest_s, "honest_in_view_s": honest_view_s,
            "ec_to_attacker_before": ec_before, "ec_to_attacker_after": ec_after,
            "ec_to_attacker_undefended": ec_plain, "ec_total": ec_total,
            "rule_counts": dict(sd.counters),
            "stale_beacons": defended.counters["stale_beacons"]}


def summarise(trials: list[dict], config: AttackConfig) -> dict:
    """Aggregate :func:`run_trial` results: detection rate (trials in view), time to detection
    median and p90 [s], share detected within 1 s, false alarms per 1000 honest vehicle-seconds
    (both denominators), EC totals, and the parameters."""
    view = [r for r in trials if r["in_view"]]
    det = [r for r in view if r["detected"]]
    ttd = np.array([r["time_to_detection"] for r in det])
    fa = sum(r["false_alarms"] for r in trials)
    hs = sum(r["honest_vehicle_s"] for r in trials)
    hv = sum(r["honest_in_view_s"] for r in trials)

    def q(p):
        return float(np.percentile(ttd, p)) if ttd.size else None

    sp = dataclasses.asdict(config.spoof)
    return {
        "scenario": config.scenario,
        "trials": len(trials),
        "trials_in_view": len(view),
        "trials_attack_accepted": sum(r["attack_beacon_accepted"] for r in trials),
        "detection_rate": len(det) / len(view) if view else None,
        "detected_within_1s": (float(np.sum(ttd <= 1.0 + 1e-9)) / len(view)) if view else None,
        "time_to_detection_median_s": q(50),
        "time_to_detection_p90_s": q(90),
        "detection_rate_all_trials": sum(r["detected"] for r in trials) / max(len(trials), 1),
        "false_alarms": fa,
        "honest_vehicle_s": hs,
        "honest_in_view_s": hv,
        "false_alarms_per_1000_vehicle_s": 1000 * fa / hs if hs else None,
        "false_alarms_per_1000_in_view_s": 1000 * fa / hv if hv else None,
        "ec_total": sum(r["ec_total"] for r in trials),
        "ec_to_attacker_before_detection": sum(r["ec_to_attacker_before"] for r in trials),
        "ec_to_attacker_after_detection": sum(r["ec_to_attacker_after"] for r in trials),
        "ec_to_attacker_without_detector": sum(r["ec_to_attacker_undefended"] for r in trials),
        "parameters": {
            "start_s": config.start, "duration_s": config.duration,
            "offset_sigma": config.offset_sigma, "replay_delay_s": config.replay_delay,
            "replay_restamp": config.replay_restamp, "ghost_range_m": list(config.ghost_range),
            "ghost_min_separation_m": config.ghost_min_separation,
            "vd_range_m": config.vd_range, "ec_range_m": config.ec_range,
            "swarm": {k: (list(v) if isinstance(v, tuple) else v)
                      for k, v in dataclasses.asdict(config.swarm).items()},
            "spoof": sp,
            "derived": {"alpha": config.spoof.alpha, "n_min": config.spoof.n_min,
                        "misses_needed_at_p_detect": config.spoof.misses_needed(
                            config.swarm.p_detect)},
        },
    }
