r"""The EC methods of the swarm study, one strategy class each, and their registry :data:`METHODS`.

:class:`~testbed.swarm.simulation.MethodSim` runs what every method shares (the network, GNSS,
beacons, trust, the intended/received bookkeeping and the statistics) and hands each EC
message's generation, and every delivered frame other than an EC message, to its method:

- ``broadcast`` (:class:`Broadcast`): one EC broadcast; everyone who decodes it has received it;
- ``feedback`` (:class:`FeedbackMethod`): a broadcast query; every UAV that decodes it unicasts
  a reply with its GNSS position and velocity at once; the sender decides as soon as it holds
  as many replies as its beacon table has neighbours (heard within the beacon module's 3 s
  neighbour timeout), or when the window :func:`pipeline.ec.feedback_reply_window_s` (that
  many replies × each reply's first-attempt worst case) after its query left the air has
  passed; it applies the intended rule to its own GNSS fix and the replies (extrapolated to
  the decision with their velocity) and unicasts the EC message to each chosen UAV. Chosen, as
  DPI's tracks, when P(intended) ≥ ``StudyConfig.select_probability`` under the reply's GNSS
  error (:func:`~testbed.swarm.selection.report_gaussian`: the neighbour's whole fix error and
  the sender's own bias, as ``dpi_ad``'s beacons, and the sender's fresh error), or (None) when
  the reply's mean satisfies the rule;
- ``feedback_rssi`` (:class:`FeedbackRssi`): the same exchange, but the sender takes each
  neighbour's distance from the reply's RSSI (log-distance inversion, σ = 5/√10 dB shadowing:
  the paper's "RSSI error model") instead of from the GNSS positions; direction and approach
  still come from the reports. With ``select_probability``: P(behind ∧ approaching) under the
  reply's GNSS error times P(within) under the RSSI range's log-normal error
  (:func:`~testbed.swarm.selection.intended_chance`);
- ``dpi`` (:class:`DpiMethod`): every UAV runs a :class:`~pipeline.mapper.DPIMapper` at the VD
  rate (10 Hz) on its VD (:mod:`testbed.swarm.sensing`) and the beacons it decoded, with its
  own GNSS fix as the observer state and that fix's error (covariance and bias/white split)
  given to the mapper, so that BIM's position gate does not reject true pairs whose difference
  holds the observer's bias. At a message's generation the sender evaluates the rule
  ``all_of(behind(), approaching(), within(R))`` on its tracks predicted (state and covariance,
  CV model) from the last VD epoch to the generation time, relative to its own GNSS fix at that
  time (the predicates must see the geometry at the moment the receivers are fixed), and
  unicasts at once to the D-IDs of those that are intended with probability ≥
  ``StudyConfig.select_probability`` (None: the rule on the track's mean, the paper's); an
  unmapped track that would be selected is skipped. The mappers' BIM gates VD/AD pairs by
  position (``StudyConfig.mapper``: ``bim_position_gate``, the χ²₃ probability of the mapper's
  beacon-fusion gate): without it the paper's weight rule gives the position feature almost no
  weight whenever an epoch's VD P-IDs lie apart, and a false alarm's track takes the D-ID of a
  far UAV. A track's birth velocity prior has σ = ``max_speed`` / 2 per axis (the
  :class:`~pipeline.mapper.Initiator`'s documented rule, "about half the swarm's top speed"):
  a narrower prior puts a fast neighbour's second detection outside the association gate;
- ``dpi_confirmed`` (:class:`DpiConfirmed`): ``dpi`` on confirmed tracks only, those with at
  least ``confirm_hits`` = 3 VD updates (the usual M-of-N confirmation before a track is acted
  on; assumption: 3 detections = 0.3 s at 10 Hz): a tentative track born from a false alarm may
  have been handed a far UAV's D-ID by BIM in its first epochs;
- ``dpi_fallback`` (:class:`DpiFallback`): ``dpi`` plus one EC broadcast when an unmapped track
  satisfies the rule;
- ``dpi_ad`` (:class:`DpiAd`): ``dpi`` plus the AD-only neighbours: the D-IDs in the sender's
  AD table that no track holds (neighbours its VD does not see or has not mapped), chosen by
  the same rule applied to their latest beacon (younger than ``ad_max_age``) extrapolated to
  the generation time: with ``select_probability``, when P(intended) under the beacon's
  Gaussian reaches it (:meth:`DpiAd.ad_candidates`: the neighbour's whole GNSS error and the
  sender's own bias, predicted with the tracks' CV model), as for a track. It uses only what
  the mapper already holds (no exchange); an AD-only neighbour's GNSS error is not reduced by VD.

Every method that chooses receivers one by one by P(intended) (``records_candidates``: all
but ``broadcast`` and ``dpi_fallback``) offers its candidates to the run's candidate log, for
the Hr–Dr curves over the threshold (:mod:`testbed.swarm.tradeoff`).

Message sizes: EC message 264-byte MSDU (assumption: an 802.11a example frame; the paper gives
none), query 28 + 20 bytes (UDP/IPv4 + sender id, position, sequence), reply 28 + 46 bytes (a
beacon-sized fix).
"""

from __future__ import annotations

import abc
from typing import ClassVar

import numpy as np

from pipeline.ec import feedback_reply_window_s, intended_mask
from pipeline.kalman import ConstantVelocity, predict
from pipeline.mapper import DPIMapper, Initiator, all_of, approaching, behind, within
from pipeline.mapper_many import step_many
from pipeline.pids import ObserverState
from testbed.errors import ConfigError
from testbed.swarm.beacons import UDP_IPV4_HEADER_BYTES
from testbed.swarm.network import BROADCAST, Delivery
from testbed.swarm.selection import beacon_gaussian, intended_chance, report_gaussian
from testbed.swarm.sensing import BeaconInbox, VDSensing, d_id, node_of
from testbed.swarm.timing import SECOND, ack_rate

EC_MSDU_BYTES = 264
QUERY_MSDU_BYTES = UDP_IPV4_HEADER_BYTES + 20
REPLY_MSDU_BYTES = UDP_IPV4_HEADER_BYTES + 46


class UnknownMethodError(ConfigError):
    """An EC method name that :data:`METHODS` does not hold."""


class ECMethod(abc.ABC):
    """One EC method on a :class:`~testbed.swarm.simulation.MethodSim` ``sim``: what the
    sender does when it generates an EC message, and what the method does with the frames it
    consumes besides EC messages. ``consumes_beacons``: the receivers feed decoded beacons to
    a mapper (the DPI methods; the trust layer then verifies them)."""

    consumes_beacons: ClassVar[bool] = False
    records_candidates: ClassVar[bool] = False
    """Addresses receivers one by one by P(intended) ≥ τ: offers its candidates to
    ``sim.candidates`` (:mod:`testbed.swarm.candidates`) when ``select_probability`` is set."""

    def __init__(self, sim):
        self.sim = sim

    @abc.abstractmethod
    def generate(self, k: int, s: int, t: float) -> None:
        """Send EC message ``k`` generated by UAV ``s`` at ``t`` [s]."""

    def on_delivery(self, d: Delivery) -> None:
        """A delivered frame that is not an EC message (beacon, query, reply): ignored."""
        return


class Broadcast(ECMethod):
    """``broadcast`` (module docstring): one EC broadcast per message."""

    def generate(self, k: int, s: int, t: float) -> None:
        self.sim.net.send(s, BROADCAST, EC_MSDU_BYTES, payload=k, kind="ec")


def gnss_frame(sim) -> tuple[ConstantVelocity, np.ndarray, np.ndarray]:
    """(CV model, sender_cov, sender_bias_cov) of a sender's view on ``sim``: the tracks' CV
    model (white acceleration ``mapper.sigma_a``); the part of the sender's fresh fix error its
    earlier fixes do not share (the tracks live in their frame); its GNSS bias, which a report
    (beacon, reply) does not share with it and which enters through the candidate."""
    return (ConstantVelocity(sim.cfg.mapper.sigma_a), sim.gnss.fresh_state_cov,
            np.diag(sim.gnss.model.bias_sigma ** 2))


class FeedbackMethod(ECMethod):
    """``feedback`` (module docstring): query, replies, a decision on the replies' GNSS fixes:
    on their means (``select_probability`` None) or by P(intended) under each reply's GNSS error
    (:func:`~testbed.swarm.selection.report_gaussian`, as ``dpi_ad``'s beacons)."""

    records_candidates: ClassVar[bool] = True

    def __init__(self, sim):
        super().__init__(sim)
        self._pending: dict[int, dict] = {}
        self._cv, self._sender_cov, self._sender_bias_cov = gnss_frame(sim)
        t = sim.cfg.network.timing
        rate = sim.cfg.network.rate_mbps
        self.reply_worst_s = (t.difs_ns + t.cw_min * t.slot_ns
                              + t.data_airtime_ns(REPLY_MSDU_BYTES, rate) + t.sifs_ns
                              + t.ack_airtime_ns(ack_rate(rate))) / SECOND

    def generate(self, k: int, s: int, t: float) -> None:
        beacons = self.sim.beacons
        fresh = beacons.heard_t[s] >= t - beacons.cfg.neighbour_timeout_s
        n_exp = int(fresh.sum())
        self._pending[k] = {"s": s, "n_exp": n_exp, "replies": [], "done": False, "t": t}
        self.sim.net.send(s, BROADCAST, QUERY_MSDU_BYTES, payload=k, kind="ec_query",
                          on_done=lambda pkt, k=k: self._query_done(pkt, k))

    def on_delivery(self, d: Delivery) -> None:
        if d.packet.kind == "ec_query":
            self._reply(d)
        elif d.packet.kind == "ec_reply":
            self._on_reply(d)

    def _reply(self, d: Delivery) -> None:
        """Every receiver of a query unicasts its GNSS fix back at once."""
        sim = self.sim
        k, s, t = d.packet.payload, d.packet.src, d.t_s
        rx = d.receivers
        pos, vel = sim.gnss.fix(rx, t, sim.paths.positions(t)[rx], sim.paths.velocities(t)[rx])
        for q, r in enumerate(rx.tolist()):
            sim.net.send(r, s, REPLY_MSDU_BYTES, payload=(k, r, t, pos[q], vel[q]),
                         kind="ec_reply")

    def _on_reply(self, d: Delivery) -> None:
        k, r, t, pos, vel = d.packet.payload
        p = self._pending[k]
        stats = self.sim.stats
        stats["replies"] += 1
        if p["done"]:
            stats["late_replies"] += 1
            return
        p["replies"].append((r, t, pos, vel, float(d.rssi_dbm[0])))
        if len(p["replies"]) >= p["n_exp"]:
            self._decide(d.t_ns, k)

    def _query_done(self, pkt, k: int) -> None:
        p = self._pending[k]
        net = self.sim.net
        if pkt.status != "sent":
            self._decide(net.now_ns, k)
            return
        window = feedback_reply_window_s(p["n_exp"], self.reply_worst_s)
        self.sim.stats["reply_window_ms"].append(1000 * window)
        net.call_in(window, self._decide, k, True)

    def _decide(self, now: int, k: int, timeout: bool = False) -> None:
        p = self._pending[k]
        if p["done"]:
            return
        p["done"] = True
        sim = self.sim
        s, t = p["s"], now / SECOND
        sim.stats["timeouts"] += timeout
        sim.stats["decision_ms"].append(1000 * (t - p["t"]))
        own_p, own_v = sim.gnss.fix([s], t, sim.paths.positions(t)[s],
                                    sim.paths.velocities(t)[s])
        if not p["replies"]:
            return
        replies = p["replies"]
        ids = np.array([r[0] for r in replies])
        tau = sim.cfg.select_probability
        if tau is None:
            chosen = ids[self._on_means(replies, t, own_p[0], own_v[0])]
        else:
            prob = self._chances(replies, t, own_p[0], own_v[0])
            chosen = ids[prob >= tau]
            if sim.candidates is not None:
                sim.candidates.offer(k, ids, prob, prob >= tau)
        for j in chosen.tolist():
            sim.net.send(s, int(j), EC_MSDU_BYTES, payload=k, kind="ec")

    def _on_means(self, replies: list[tuple], t: float, own_p, own_v) -> np.ndarray:
        """The rule on each reply's state extrapolated to ``t`` (the paper's mean rule)."""
        tr = np.array([r[1] for r in replies])
        pos = np.array([r[2] for r in replies]) + \
            (t - tr)[:, None] * np.array([r[3] for r in replies])
        vel = np.array([r[3] for r in replies])
        return intended_mask(own_p, own_v, pos, vel, self.sim.cfg.rule,
                             self._distances(replies))

    def _chances(self, replies: list[tuple], t: float, own_p, own_v) -> np.ndarray:
        """P(intended) of each reply under its GNSS error (and, for ``feedback_rssi``, its
        RSSI range's log-normal error) (:mod:`testbed.swarm.selection`)."""
        sim = self.sim
        x0 = np.array([np.r_[r[2], r[3]] for r in replies], float)
        k = len(replies)
        x, P = report_gaussian(x0, np.broadcast_to(sim.gnss.position_cov, (k, 3, 3)),
                               np.broadcast_to(sim.gnss.velocity_cov, (k, 3, 3)),
                               t - np.array([r[1] for r in replies], float),
                               self._sender_bias_cov, self._cv)
        ranges = self._distances(replies)
        return intended_chance(own_p, own_v, x, P, sim.cfg.rule, sender_cov=self._sender_cov,
                               ranges=ranges, range_sigma_ln=sim.cfg.channel.sigma_ln_range)

    def _distances(self, replies: list[tuple]) -> np.ndarray | None:
        """The replying neighbours' distances [m] for the rule; None: from the GNSS fixes."""
        return None


class FeedbackRssi(FeedbackMethod):
    """``feedback_rssi`` (module docstring): each neighbour's distance from its reply's RSSI."""

    def _distances(self, replies: list[tuple]) -> np.ndarray:
        return self.sim.cfg.channel.range_from_rssi(np.array([r[4] for r in replies]))


class DpiMethod(ECMethod):
    """``dpi`` (module docstring): a mapper per UAV on its VD and beacons, and the sender
    addresses the mapped tracks the rule selects. ``falls_back``: an unmapped selected track
    makes the sender broadcast (``dpi_fallback``) instead of being skipped."""

    consumes_beacons: ClassVar[bool] = True
    records_candidates: ClassVar[bool] = True
    falls_back: ClassVar[bool] = False

    def __init__(self, sim):
        super().__init__(sim)
        cfg, n = sim.cfg, sim.cfg.uavs
        self.vd_rng = np.random.default_rng(sim.vd_seed)
        self.inbox = BeaconInbox(n, sim.gnss, cfg.channel, sim.swarm.wings, sim.swarm.colours,
                                 cfg.sensing.gate_m)
        self.sensing = VDSensing(cfg.sensing, sim.swarm.wings, sim.swarm.colours)
        birth = Initiator(sigma_v0=cfg.max_speed / 2)  # the Initiator's documented rule
        # the tracks live in the frame of the sender's earlier fixes: its fresh fix at the
        # message adds the fix's unshared error; a beacon is not in that frame: the sender's
        # bias enters through the candidate (the rule reads only p_j − p_s)
        self._cv, self._sender_cov, self._sender_bias_cov = gnss_frame(sim)
        self.mappers = [DPIMapper(cfg.mapper, initiator=birth) for _ in range(n)]
        self.predicate = self._rule_predicate()
        period = round(SECOND / cfg.sensing.vd_rate_hz)
        for k in range(int(cfg.end_s * SECOND // period) + 1):
            sim.net.call_at(k * period, self._vd_tick)

    def _rule_predicate(self):
        """The rule as a track predicate (used when ``select_probability`` is None)."""
        return all_of(behind(self.sim.cfg.rule.half_angle_rad), approaching(),
                      within(self.sim.cfg.rule.radius_m))

    # -- beacons and VD -----------------------------------------------------------------------
    def on_delivery(self, d: Delivery) -> None:
        if d.packet.kind != "beacon":
            return
        sim = self.sim
        rx, rssi, b = d.receivers, d.rssi_dbm, d.packet.payload
        if sim.trust is not None:
            rx, rssi, b = sim.trust.incoming(d.t_s, rx, rssi, b, sim.paths.positions(d.t_s))
        if b is not None:
            self.inbox.on_beacon(rx, rssi, b)

    def _vd_tick(self, now: int) -> None:
        """One VD epoch: every UAV's mapper steps on its VD and the beacons it decoded."""
        sim = self.sim
        t = now / SECOND
        P, V = sim.paths.positions(t), sim.paths.velocities(t)
        det = self.sensing.sense(t, P, V, self.vd_rng)
        own_p, own_v = sim.gnss.fix(np.arange(sim.cfg.uavs), t, P, V)
        own_cov = sim.gnss.position_cov  # the fix's own error: the mapper must know it
        scoring = t >= sim.cfg.warmup_s
        stepping, vds, ads = [], [], []
        taken = self.inbox.take_many(np.arange(len(self.mappers)), own_p)
        for i, mapper in enumerate(self.mappers):
            if sim.trust is not None:
                det.pids[i], det.truth[i] = sim.trust.vd(t, det.pids[i], det.truth[i])
            vd = det.pids[i]
            ad = taken[i]
            if sim.trust is not None:
                ad = sim.trust.ad(t, ad)
            if not vd and not ad and not mapper.tracks:
                continue
            stepping.append(i)
            vds.append(vd)
            ads.append(ad)
        headings = [float(np.arctan2(own_v[i, 1], own_v[i, 0])) for i in stepping]
        observers = ObserverState.many(t, own_p[stepping], own_v[stepping], headings, own_cov,
                                       sim.gnss.model.bias_sigma, sim.gnss.model.white_sigma)
        inputs = [(t, obs, vd, ad) for obs, vd, ad in zip(observers, vds, ads, strict=True)]
        # the mappers are independent: one batched step of all of them (pipeline.mapper_many)
        stepped = step_many([self.mappers[i] for i in stepping], inputs)
        for i, (_, _, vd, _), tracks in zip(stepping, inputs, stepped, strict=True):
            if sim.probe is not None:
                sim.probe.on_tracks(t, i, tracks, det.truth[i])
            sim.stats["mapper_steps"] += 1
            sim.stats["vd_detections"] += len(vd)
            if scoring:
                self._score(tracks, det.truth[i])

    def _score(self, tracks, truth) -> None:
        """Count the VD-updated tracks of real UAVs, those mapped and those mapped right."""
        st = self.sim.stats
        for tr in tracks:
            if tr.vd_index is None or truth[tr.vd_index] < 0:
                continue
            st["map_total"] += 1
            st["map_assigned"] += tr.d_id is not None
            st["map_correct"] += tr.d_id == d_id(truth[tr.vd_index])

    # -- EC -----------------------------------------------------------------------------------
    def generate(self, k: int, s: int, t: float) -> None:
        sim = self.sim
        mapper = self.mappers[s]
        obs, view = self._view(s, t, mapper)
        sd = mapper.spoof_detector
        prob = self._chances(view, obs)
        sel = self._selected(view, obs, prob)
        chosen = [tr.d_id for tr, ok in zip(view, sel, strict=True) if ok
                  and tr.d_id is not None and (sd is None or not sd.is_flagged(tr.d_id))]
        if sim.candidates is not None and view:
            self._offer(k, view, prob, sel, sd)
        chosen += self._beacon_only(mapper, obs, t, k)
        for d in chosen:
            sim.net.send(s, node_of(d), EC_MSDU_BYTES, payload=k, kind="ec")
        unmapped = [tr for tr, ok in zip(view, sel, strict=True) if ok and tr.d_id is None]
        if sim.probe is not None:
            sim.probe.on_select(k, s, t, mapper, chosen, bool(unmapped) and self.falls_back,
                                obs, view)
        if unmapped:
            self._on_unmapped(k, s, unmapped)

    def _offer(self, k: int, view, prob: np.ndarray, sel: list[bool], sd) -> None:
        """Offer message ``k``'s addressable tracks (a D-ID, not flagged) to the candidate log."""
        keep = [j for j, tr in enumerate(view)
                if tr.d_id is not None and (sd is None or not sd.is_flagged(tr.d_id))]
        self.sim.candidates.offer(k, [node_of(view[j].d_id) for j in keep], prob[keep],
                                  [sel[j] for j in keep])

    def _beacon_only(self, mapper: DPIMapper, obs: ObserverState, t: float,
                     k: int | None = None) -> list[str]:
        """D-IDs addressed besides the tracks' (``dpi_ad``'s AD-only neighbours): none."""
        return []

    def _on_unmapped(self, k: int, s: int, unmapped: list) -> None:
        """Selected tracks without a D-ID: skipped (counted)."""
        self.sim.stats["unmapped_skipped"] += len(unmapped)

    def _view(self, s: int, t: float, mapper: DPIMapper):
        """Sender ``s``'s view at generation time ``t`` [s] (module docstring): its own GNSS fix
        at ``t`` as the observer state and its tracks predicted with their velocity from the
        last VD epoch (up to one VD period earlier) to ``t``."""
        sim = self.sim
        p, v = sim.gnss.fix([s], t, sim.paths.positions(t)[s], sim.paths.velocities(t)[s])
        obs = ObserverState(t, p[0], v[0], float(np.arctan2(v[0, 1], v[0, 0])))
        tracks = mapper.tracks
        if not tracks:
            return obs, []
        dt = np.array([t - tr.t for tr in tracks])
        x, P = predict(np.array([tr.x for tr in tracks]), np.array([tr.P for tr in tracks]),
                       np.maximum(dt, 0.0), self._cv)
        view = [tr._replace(t=t, x=x[j], P=P[j]) for j, tr in enumerate(tracks)]
        return obs, view

    def _selected(self, view, obs: ObserverState, prob: np.ndarray | None) -> list[bool]:
        """Which tracks of ``view`` the sender addresses (:attr:`StudyConfig
        .select_probability`; ``prob``: :meth:`_chances`)."""
        if prob is None:
            return [bool(self.predicate(tr, obs)) for tr in view]
        return (prob >= self.sim.cfg.select_probability).tolist()

    def _chances(self, view, obs: ObserverState) -> np.ndarray | None:
        """P(intended) of the tracks of ``view`` under their Gaussian; None with the mean rule
        or no tracks."""
        if self.sim.cfg.select_probability is None or not view:
            return None
        return intended_chance(obs.position, obs.velocity, np.array([tr.x for tr in view]),
                               np.array([tr.P for tr in view]), self.sim.cfg.rule,
                               sender_cov=self._sender_cov)


class DpiConfirmed(DpiMethod):
    """``dpi_confirmed`` (module docstring): only tracks with ``confirm_hits`` VD updates."""

    def _rule_predicate(self):
        return all_of(super()._rule_predicate(),
                      lambda tr, o, h=self.sim.cfg.confirm_hits: tr.hits >= h)

    def _chances(self, view, obs: ObserverState) -> np.ndarray | None:
        prob = super()._chances(view, obs)
        if prob is None:
            return None
        # an unconfirmed track is never addressed: P 0 is below every threshold in (0, 1)
        return prob * np.array([tr.hits >= self.sim.cfg.confirm_hits for tr in view])


class DpiFallback(DpiMethod):
    """``dpi_fallback`` (module docstring): an EC broadcast when a selected track is unmapped."""

    falls_back: ClassVar[bool] = True
    records_candidates: ClassVar[bool] = False  # its broadcasts are no per-candidate choice

    def _on_unmapped(self, k: int, s: int, unmapped: list) -> None:
        self.sim.stats["fallback_broadcasts"] += 1
        self.sim.net.send(s, BROADCAST, EC_MSDU_BYTES, payload=k, kind="ec")


class DpiAd(DpiMethod):
    """``dpi_ad`` (module docstring): ``dpi`` plus the AD-only neighbours the rule selects."""

    def _beacon_only(self, mapper: DPIMapper, obs: ObserverState, t: float,
                     k: int | None = None) -> list[str]:
        return self._ad_only(mapper, obs, t, k)

    def _ad_only(self, mapper: DPIMapper, obs: ObserverState, t: float,
                 k: int | None = None) -> list[str]:
        """D-IDs of the AD P-IDs no track holds (younger than ``ad_max_age``, with a velocity,
        not flagged) whose beacon state, extrapolated to ``t``, satisfies the rule relative to
        ``obs``: by the tracks' rule (:meth:`_selected`), with P(intended) under
        :meth:`ad_candidates`' Gaussian when ``select_probability`` is set (then offered to
        the candidate log as message ``k``'s when given)."""
        live = mapper.ad_only(t)
        if not live:
            return []
        x, P = self.ad_candidates(live, t)
        rule = self.sim.cfg.rule
        p = self.sim.cfg.select_probability
        if p is None:
            mask = intended_mask(obs.position, obs.velocity, x[:, :3], x[:, 3:], rule)
        else:
            prob = intended_chance(obs.position, obs.velocity, x, P, rule,
                                   sender_cov=self._sender_cov)
            mask = prob >= p
            if k is not None and self.sim.candidates is not None:
                self.sim.candidates.offer(k, [node_of(b.d_id) for b in live], prob, mask)
        return [b.d_id for b, m in zip(live, mask, strict=True) if m]

    def ad_candidates(self, beacons, t: float) -> tuple[np.ndarray, np.ndarray]:
        """States (k, 6) and covariances (k, 6, 6) [m, m/s] at ``t`` [s] of the neighbours
        that only ``beacons`` (ADPIDs with a velocity) report, as error of the relative state
        against this sender's fix at ``t`` less its fresh part (``sender_cov``): the beacon's
        fix (its sender's whole GNSS error, ``position_cov`` and ``velocity_cov``) plus this
        sender's own GNSS bias (the beacon is not in the frame of its earlier fixes, as the
        tracks are), predicted to ``t`` with the tracks' CV model (white acceleration
        ``sigma_a``)."""
        return beacon_gaussian(beacons, t, self._sender_bias_cov, self._cv)


METHODS: dict[str, type[ECMethod]] = {
    "broadcast": Broadcast,
    "feedback": FeedbackMethod,
    "feedback_rssi": FeedbackRssi,
    "dpi": DpiMethod,
    "dpi_confirmed": DpiConfirmed,
    "dpi_fallback": DpiFallback,
    "dpi_ad": DpiAd,
}


def method_class(name: str) -> type[ECMethod]:
    """The strategy class of EC method ``name``; :class:`UnknownMethodError` if none."""
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise UnknownMethodError(f"study.methods: unknown {[name]}, choose from "
                                 f"{tuple(METHODS)}") from None
