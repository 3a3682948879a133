r"""Why DPI-Mapping misses intended receivers and disturbs unintended ones: a per-cause breakdown.

A :class:`Probe` rides along one ``dpi*`` :class:`~testbed.swarm.study.MethodSim` (it only
records, the simulation is unchanged): after every mapper step it notes which true UAV each
track follows (the truth index of the VD P-ID that last updated it; −1 = a false alarm), and at
every EC message it keeps the sender's tracks, observer state and chosen D-IDs.
:func:`classify` then puts every (message, receiver) pair that went wrong into one cause.

Missed intended receiver j of sender s (counted in NI), first matching cause:

- ``network_loss``: s sent to j (unicast to ``d_id(j)`` or the fallback broadcast), j did not
  decode it;
- ``outside_vd``: no track of s follows j and j lies outside s's VD coverage at generation
  (:func:`in_vd_coverage`: camera FOVs/ring and distance bins with recall > 0, radar range and
  elevation);
- ``missed_detection``: inside coverage, but s's VD did not detect j in the last ``max_coast``;
- ``no_track``: detected recently, yet no live track follows j (its points updated another
  track); with ``dpi_ad`` these three get a suffix: ``+ad_no_beacon`` (s holds no beacon of j
  younger than ``ad_max_age``) or ``+ad_predicate_error`` (the rule on j's beacon rejected it),
  or become ``d_id_elsewhere`` (below);
- ``unmapped_no_beacon`` / ``unmapped``: j's track has no D-ID, and s holds no beacon of j
  younger than ``ad_max_age`` / it does;
- ``d_id_elsewhere``: j's track has no D-ID or another one, and ``d_id(j)`` sits on another
  track (a false alarm's or another UAV's) that was not selected;
- ``wrong_d_id``: j's track carries another UAV's D-ID;
- ``predicate_stale`` / ``predicate_track_error``: j's track carries ``d_id(j)`` but fails the
  selection predicate; stale when the truth rule, applied to the true states at the track's
  time stamp (the last VD epoch), also rejects j (j became intended after the epoch), else the
  track's error made the predicate wrong (suffix: the first predicate the track fails,
  ``:within``, ``:behind``, ``:approaching``, or ``:other`` for an extra one such as
  confirmation).

Disturbed unintended receiver r (counted in RU): ``fallback_broadcast`` (reached by the
fallback broadcast only), else by the selected track holding ``d_id(r)``: ``clutter_track``
(it follows a false alarm), ``wrong_d_id`` (it follows another UAV), ``predicate_stale`` (it
follows r and the truth rule at the track's time accepts r), ``predicate_track_error:<which>``
(it follows r; the first part of the truth rule that rejects r at generation: ``within``,
``behind``, ``approaching``); ``ad_only_error`` (``dpi_ad``: chosen from its beacon alone).

The predicates are judged on the tracks and observer state the sender evaluated them on
(:meth:`Probe.on_select`); "the track's time" is its last VD epoch.

Positions [m], velocities [m/s], times [s], world ENU. The command line is
``dpi-testbed swarm diagnose`` (:mod:`testbed.commands.swarm`).
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter

import numpy as np

from pipeline.ec import IntendedRule, intended_mask
from pipeline.mapper import DPIMapper, Track, approaching, behind, within
from pipeline.pids import ObserverState
from testbed.swarm.sensing import SensingConfig, d_id, wrap


@dataclasses.dataclass(frozen=True)
class Selection:
    """What sender ``s`` knew when it addressed message ``k`` at ``t`` [s]: its ``observer``
    state and ``tracks`` (the last mapper step's), the true node each track followed
    (``truth_of``: p_id → node, −1 false alarm), the live AD D-IDs, the chosen D-IDs and whether
    it added the fallback broadcast."""

    k: int
    s: int
    t: float
    observer: ObserverState | None
    tracks: tuple[Track, ...]
    truth_of: dict[int, int]
    ad_live: frozenset[str]
    chosen: tuple[str, ...]
    fallback: bool
    epoch_t: float  # [s] the mapper's last step (the tracks' VD epoch)


class Probe:
    """Records the dpi path of one :class:`~testbed.swarm.study.MethodSim` (module docstring).

    ``n``: nodes; ``max_coast`` [s]: how far back a VD detection counts as recent (the
    mapper's :class:`~pipeline.mapper.Deleter` horizon, 1 s)."""

    def __init__(self, n: int, max_coast: float = 1.0):
        self.truth_of: list[dict[int, int]] = [{} for _ in range(n)]
        self.last_detected = np.full((n, n), -np.inf)  # [observer, target] time [s]
        self.max_coast = max_coast
        self.selections: dict[int, Selection] = {}

    def on_tracks(self, t: float, i: int, tracks: list[Track], truth: list[int]) -> None:
        """After observer ``i``'s mapper step at ``t``: ``tracks`` and this epoch's VD truth
        (node per VD P-ID, −1 false alarm)."""
        old = self.truth_of[i]
        self.truth_of[i] = {tr.p_id: (int(truth[tr.vd_index]) if tr.vd_index is not None
                                      else old.get(tr.p_id, -1)) for tr in tracks}
        seen = [j for j in truth if j >= 0]
        if seen:
            self.last_detected[i, seen] = t

    def on_select(self, k: int, s: int, t: float, mapper: DPIMapper, chosen, fallback: bool,
                  observer: ObserverState | None = None, tracks=None) -> None:
        """At message ``k`` from ``s`` at ``t``: the sender's ``mapper``, its choice, and the
        ``observer`` state and ``tracks`` the predicates were evaluated on (default: the
        mapper's last step's)."""
        age = mapper.config.ad_max_age
        live = frozenset(d for d, b in mapper.ad.items() if t - b.t <= age)
        self.selections[k] = Selection(
            k, s, t, mapper.observer if observer is None else observer,
            tuple(mapper.tracks if tracks is None else tracks), dict(self.truth_of[s]), live,
            tuple(chosen), bool(fallback), mapper.t if mapper.t is not None else t)


def in_vd_coverage(cfg: SensingConfig, p_s: np.ndarray, v_s: np.ndarray,
                   p_j: np.ndarray) -> bool:
    """Whether a target at ``p_j`` (3,) [m] can be detected at all by an observer at ``p_s``
    flying with ``v_s`` (3,) [m/s] (heading atan2(v_y, v_x)): the geometry of
    :class:`~testbed.swarm.sensing.VDSensing` (a camera's azimuth FOV, its ±vfov/2 band for
    ``"ring"`` coverage, a distance bin with recall > 0; or the radar's range and elevation)."""
    d = np.asarray(p_j, float) - np.asarray(p_s, float)
    r = float(np.linalg.norm(d))
    if r == 0:
        return False
    phi = math.asin(max(-1.0, min(1.0, d[2] / r)))
    rc = cfg.radar
    lo, hi = rc.elevation_limits_rad
    if rc.min_range_m <= r <= rc.max_range_m and lo <= phi <= hi:
        return True
    if not cfg.camera_count or cfg.camera.recall_at(np.array([r]))[0] <= 0:
        return False
    if cfg.vd_coverage == "ring" and abs(phi) > math.radians(cfg.camera_vfov_deg) / 2:
        return False
    if cfg.vd_coverage == "sphere" and cfg.camera_count * cfg.camera_hfov_deg >= 360:
        return True
    spacing = 2 * math.pi / cfg.camera_count
    off = float(wrap(np.array(math.atan2(d[1], d[0]) - math.atan2(v_s[1], v_s[0]))))
    return abs(float(wrap(np.array(off - round(off / spacing) * spacing)))) <= \
        math.radians(cfg.camera_hfov_deg) / 2


def _first_failing(tr: Track, o: ObserverState, rule: IntendedRule) -> str:
    for name, pred in (("within", within(rule.radius_m)), ("behind", behind(rule.half_angle_rad)),
                       ("approaching", approaching())):
        if not pred(tr, o):
            return name
    return "other"


def _truth_failing(p_s, v_s, p_j, v_j, rule: IntendedRule) -> str:
    d = p_j - p_s
    if np.linalg.norm(d) > rule.radius_m:
        return "within"
    if not intended_mask(p_s, v_s, p_j[None], v_j[None],
                         dataclasses.replace(rule, radius_m=1e12))[0]:
        return "behind" if d @ (v_j - v_s) < 0 else "approaching"
    return "other"


@dataclasses.dataclass
class Breakdown:
    """Counts per cause (module docstring): ``missed`` (sums to NI), ``disturbed`` (sums to
    RU), and the run's ``ri``, ``ni``, ``ru``, ``messages``, ``chosen`` (D-IDs addressed)."""

    missed: Counter
    disturbed: Counter
    ri: int = 0
    ni: int = 0
    ru: int = 0
    messages: int = 0
    chosen: int = 0

    def __add__(self, other: Breakdown) -> Breakdown:
        return Breakdown(self.missed + other.missed, self.disturbed + other.disturbed,
                         self.ri + other.ri, self.ni + other.ni, self.ru + other.ru,
                         self.messages + other.messages, self.chosen + other.chosen)

    def as_dict(self) -> dict:
        return {"ri": self.ri, "ni": self.ni, "ru": self.ru, "messages": self.messages,
                "chosen": self.chosen, "missed": dict(self.missed.most_common()),
                "disturbed": dict(self.disturbed.most_common())}


def classify(sim, probe: Probe) -> Breakdown:
    """Breakdown of a finished dpi ``sim`` (:class:`~testbed.swarm.study.MethodSim` built with
    ``probe``): every missed intended and every disturbed unintended receiver gets one cause."""
    rule, paths = sim.cfg.rule, sim.paths
    missed, disturbed = Counter(), Counter()
    out = Breakdown(missed, disturbed)
    for k, sel in sorted(probe.selections.items()):
        want = {int(j) for j in sim.intended[k]}
        got = set(sim.received[k])
        out.messages += 1
        out.chosen += len(sel.chosen)
        out.ri += len(want & got)
        out.ni += len(want - got)
        out.ru += len(got - want)
        P, V = paths.positions(sel.t), paths.velocities(sel.t)
        chosen = set(sel.chosen)
        holder = {tr.d_id: tr for tr in sel.tracks if tr.d_id is not None}
        for j in sorted(want - got):
            missed[_miss_cause(sim, probe, sel, j, chosen, holder, P, V)] += 1
        for r in sorted(got - want):
            if d_id(r) not in chosen:
                disturbed["fallback_broadcast"] += 1
                continue
            tr = holder.get(d_id(r))
            if tr is None:  # dpi_ad: chosen from its beacon alone
                disturbed["ad_only_error"] += 1
                continue
            u = sel.truth_of.get(tr.p_id, -1)
            if u < 0:
                disturbed["clutter_track"] += 1
            elif u != r:
                disturbed["wrong_d_id"] += 1
            else:
                Pt, Vt = paths.positions(sel.epoch_t), paths.velocities(sel.epoch_t)
                if intended_mask(Pt[sel.s], Vt[sel.s], Pt[r][None], Vt[r][None], rule)[0]:
                    disturbed["predicate_stale"] += 1
                else:
                    why = _truth_failing(P[sel.s], V[sel.s], P[r], V[r], rule)
                    disturbed[f"predicate_track_error:{why}"] += 1
    return out


def _miss_cause(sim, probe: Probe, sel: Selection, j: int, chosen, holder, P, V) -> str:
    s, dj = sel.s, d_id(j)
    if dj in chosen or sel.fallback:
        return "network_loss"
    mine = [tr for tr in sel.tracks if sel.truth_of.get(tr.p_id, -1) == j]
    if not mine:
        if not in_vd_coverage(sim.cfg.sensing, P[s], V[s], P[j]):
            vd = "outside_vd"
        elif probe.last_detected[s, j] < sel.t - probe.max_coast:
            vd = "missed_detection"
        else:
            vd = "no_track"
        if sim.method != "dpi_ad":
            return vd
        if dj in holder:
            return "d_id_elsewhere"
        return f"{vd}+" + ("ad_predicate_error" if dj in sel.ad_live else "ad_no_beacon")
    right = [tr for tr in mine if tr.d_id == dj]
    if right:
        tr = right[0]
        Pt, Vt = sim.paths.positions(sel.epoch_t), sim.paths.velocities(sel.epoch_t)
        if not intended_mask(Pt[s], Vt[s], Pt[j][None], Vt[j][None], sim.cfg.rule)[0]:
            return "predicate_stale"
        return f"predicate_track_error:{_first_failing(tr, sel.observer, sim.cfg.rule)}"
    if dj in holder:
        return "d_id_elsewhere"
    if all(tr.d_id is None for tr in mine):
        return "unmapped" if dj in sel.ad_live else "unmapped_no_beacon"
    return "wrong_d_id"


def diagnose_run(cfg, seed: int, run: int, method: str = "dpi") -> tuple[Breakdown, dict]:
    """Simulate ``method`` (a dpi variant) on run ``run`` of the sweep seeded ``seed`` with a
    :class:`Probe`; returns (breakdown, the method's metrics row)."""
    from testbed.swarm.study import MethodSim, make_swarm, run_seed

    swarm = make_swarm(cfg, run_seed(seed, cfg.uavs, cfg.max_speed, run))
    probe = Probe(cfg.uavs)
    sim = MethodSim(cfg, swarm, method, probe=probe)
    row = sim.run()
    return classify(sim, probe), row
