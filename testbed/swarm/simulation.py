"""One EC method's network simulation on a run's swarm (:mod:`testbed.swarm.study`).

:class:`MethodSim` holds what every EC method shares: the 802.11 network on the run's paths,
the GNSS fixes, the adaptive beacons, the optional trust layer, the intended receivers fixed at
each message's generation, the first reception of each message by each UAV, and the statistics
behind the metrics row. What a method does is its strategy's
(:mod:`testbed.swarm.methods`). Latency = generation → first reception by an intended UAV;
scores: :class:`pipeline.ec.ECCounts`; mapping accuracy (DPI methods): share of VD-updated
tracks of real UAVs (after warm-up) that carry the right D-ID, precision the same among mapped
tracks. A method that selects receivers by P(intended) logs its candidates
(:attr:`MethodSim.candidates`, :meth:`MethodSim.candidate_records`) for the Hr–Dr trade-off
curves (:mod:`testbed.swarm.tradeoff`); the log changes nothing in the simulation.
"""

from __future__ import annotations

import numpy as np

from pipeline.ec import ECCounts, intended_receivers
from testbed.swarm.beacons import BeaconService
from testbed.swarm.candidates import RECORD_FLOOR, CandidateLog
from testbed.swarm.methods import method_class
from testbed.swarm.network import Delivery, Network
from testbed.swarm.sensing import GnssBeacon, SwarmGnss
from testbed.swarm.timing import SECOND
from testbed.swarm.trust import SwarmTrust, beacon_msdu_bytes


def _fresh(seed: np.random.SeedSequence) -> np.random.SeedSequence:
    """An unused copy of ``seed`` (every method's simulation draws the same streams)."""
    return np.random.SeedSequence(seed.entropy, spawn_key=seed.spawn_key)


def _trust_seed(swarm) -> np.random.SeedSequence:
    """The swarm's trust seed; a hand-built Swarm without one: a child key of its first."""
    ts = swarm.trust_seed
    if ts is None:
        ts = np.random.SeedSequence(swarm.seeds[0].entropy,
                                    spawn_key=(*swarm.seeds[0].spawn_key, 2**31))
    return _fresh(ts)


class MethodSim:
    """EC method ``method`` (a name of :data:`~testbed.swarm.methods.METHODS`) simulated on
    ``swarm`` (a :class:`~testbed.swarm.study.Swarm`) with ``cfg`` (its
    :class:`~testbed.swarm.study.StudyConfig`; module docstring). ``probe``: an optional
    observer of the DPI path (:class:`testbed.experiments.swarm_diagnose.Probe`): ``on_tracks``
    after every mapper step, ``on_select`` after every DPI selection; it never changes the
    simulation. What is particular to the method lives in ``sim.strategy``."""

    def __init__(self, cfg, swarm, method: str, probe=None):
        strategy = method_class(method)
        self.cfg, self.swarm, self.method = cfg, swarm, method
        self.probe = probe
        n = cfg.uavs
        s_net, s_bcn, s_gnss, s_vd = (_fresh(s) for s in swarm.seeds)
        self.vd_seed = s_vd
        self.paths = swarm.paths
        self.net = Network(n, self.paths, cfg.channel, np.random.default_rng(s_net), cfg.network,
                           keep_packets=False)
        self.gnss = SwarmGnss(n, cfg.sensing.gnss, np.random.default_rng(s_gnss))
        self.beacons = BeaconService(self.net, np.random.default_rng(s_bcn),
                                     size_bytes=beacon_msdu_bytes(cfg.auth),
                                     payload_fn=self._beacon_payload)
        self.trust = None
        if cfg.faults is not None or cfg.auth != "none":
            self.trust = SwarmTrust(n, cfg.faults, cfg.auth, self.gnss, swarm.wings,
                                    swarm.colours, _trust_seed(swarm), strategy.consumes_beacons,
                                    cfg.auth_shared_tag_cache, cfg.sensing.gate_m)
        self.received: list[dict[int, float]] = []
        self.intended: list[np.ndarray] = []
        self.t_gen: list[float] = []
        self.stats = {"replies": 0, "reply_window_ms": [], "fallback_broadcasts": 0,
                      "late_replies": 0, "timeouts": 0, "decision_ms": [],
                      "unmapped_skipped": 0, "map_total": 0, "map_correct": 0,
                      "map_assigned": 0, "mapper_steps": 0, "vd_detections": 0}
        self.candidates = (CandidateLog() if cfg.select_probability is not None
                           and strategy.records_candidates else None)
        self.net.add_receiver(self._on_delivery)
        self.strategy = strategy(self)
        for k, (tg, s) in enumerate(swarm.schedule):
            self.net.call_at(round(tg * SECOND), self._generate, k, s)

    def _beacon_payload(self, node, seq, t_s, position, velocity):
        p, v = self.gnss.fix([node], t_s, position, velocity)
        b = GnssBeacon(node, seq, t_s, p[0], v[0])
        return b if self.trust is None else self.trust.outgoing(b)

    def _generate(self, now: int, k: int, s: int) -> None:
        """EC message ``k`` from ``s``: fix its intended receivers, then let the method send."""
        t = now / SECOND
        P, V = self.paths.positions(t), self.paths.velocities(t)
        self.intended.append(intended_receivers(s, P, V, self.cfg.rule))
        self.received.append({})
        self.t_gen.append(t)
        self.strategy.generate(k, s, t)

    def _on_delivery(self, d: Delivery) -> None:
        if d.packet.kind != "ec":
            self.strategy.on_delivery(d)
            return
        got = self.received[d.packet.payload]
        for r in d.receivers.tolist():
            got.setdefault(r, d.t_s)

    def run(self) -> dict:
        """Simulate to ``cfg.end_s`` and return this method's metrics row (no wall times)."""
        self.net.run(self.cfg.end_s)
        c = ECCounts()
        for want, got, tg in zip(self.intended, self.received, self.t_gen, strict=True):
            c.add(want, got, tg)
        lat = np.array(c.latencies_s) * 1000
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
            "events": nc.events, **self._stats_columns(),
        }
        if self.trust is not None:
            row.update(self.trust.row())
        return row

    def candidate_records(self) -> dict[str, list] | None:
        """After :meth:`run`: the (message, candidate) records of this method
        (:meth:`~testbed.swarm.candidates.CandidateLog.records`); None when it logs none."""
        if self.candidates is None:
            return None
        return self.candidates.records(self.intended, self.received,
                                       min(RECORD_FLOOR, self.cfg.select_probability))

    def _stats_columns(self) -> dict:
        """The row's mapping, feedback and fallback columns from :attr:`stats`."""
        st = self.stats
        return {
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
