r"""The DPI-Mapping tracker: the D-ID ⇄ P-ID table the EC service queries (paper §II-B, §III).

:meth:`DPIMapper.step` composes roles, each with one job: input checks and VD conversion
(:mod:`pipeline.step_input`, MUCM for polar measurements, biased ranges divided by their
registered scale, :mod:`pipeline.range_scale`), the tracks (:class:`~pipeline.tracks
.TrackStore`: a :class:`~pipeline.kalman.KalmanBank` CV filter and each track's P-ID, D-ID and
bookkeeping), association and VD updates (:class:`~pipeline.fusion.VDUpdater`), births and
deaths (:class:`Initiator`, :class:`Deleter`), the AD table of latest beacons
(:class:`~pipeline.ad_table.ADTable`), D-ID assignment by BIM when new beacons arrived
(:class:`~pipeline.bim_mapping.BIMMapper`), an optional spoof veto
(:class:`~pipeline.spoof_veto.SpoofVeto`) and beacon fusion at the beacons' own time stamps
(:class:`~pipeline.fusion.BeaconFuser`).

Own position and GNSS bias
--------------------------
The observer's position is its own GNSS fix (error = bias ``b_o`` + white ``w_o``). Each track
is kept in the frame of that fix, ``q = p + b_o``, so a VD point ``y + o`` measures ``q`` with
covariance ``R + Σ_wo``, and relative quantities (what the EC rule reads) are right. A beacon
measures ``q + β + w_s`` with ``β = b_s − b_o``; with ``gnss_bias_model`` each track estimates β
as a Gauss–Markov state, restarted whenever its D-ID changes.

Outputs: :class:`Track` records; queries :meth:`DPIMapper.d_id_of`, :meth:`DPIMapper.p_id_of`,
:meth:`DPIMapper.select` (predicates from :mod:`pipeline.ec`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from .ad_table import ADTable
from .association import CosineAssociator, MahalanobisAssociator
from .bim import bim_match
from .bim_mapping import BIMMapper, Matcher
from .ec import Predicate, all_of, approaching, behind, within
from .errors import InputError
from .features import ADBatch, FeatureSet, VDBatch
from .fusion import BeaconFuser, VDUpdater
from .imm import IMMBank
from .kalman import (
    ConstantVelocity,
    CorrelatedRangeError,
    GaussMarkovBias,
    KalmanBank,
    error_jacobian,
)
from .mapper_config import MapperConfig
from .pids import ADPID, VDPID, ObserverState
from .range_scale import RangeScaleRegistration
from .spoof_veto import SpoofVeto, check_spoof_detector
from .step_input import convert_vd, declared_errors, validate_step, vd_batch
from .tracks import Deleter, Initiator, Track, TrackStore

__all__ = ["DPIMapper", "Deleter", "Initiator", "MapperConfig", "Predicate", "Track",
           "all_of", "approaching", "behind", "vd_batch", "within"]

_COUNTERS = ("stale_beacons", "gated_beacons", "bim_runs", "births", "deaths", "spoof_unmapped",
             "spoof_vetoed", "spoof_beacons", "late_beacons", "late_beacons_dropped",
             "bim_gated_pairs")

ANALYSIS_FAST_TAU = 0.3
"""[s] the error analysis's default time constant of the range's fast part; every point that
declares that part declares its own (``polar.range_fast_tau``), and one that does not has none
(variance 0), so the default only fills the layout."""


def _associator(spec):
    if spec == "mahalanobis":
        return MahalanobisAssociator()
    if spec == "cosine":
        return CosineAssociator()
    if not callable(spec):
        raise InputError(f"associator: 'mahalanobis', 'cosine' or a callable, not {spec!r}")
    return spec


class DPIMapper:
    """D-ID ⇄ P-ID mapping for one observer; :meth:`step` once per epoch.

    ``features``: a :class:`FeatureSet` (default: position, velocity, wing type, colour, with
    the kernel the config's ``bim_covariance`` asks for).
    ``matcher``: ``f(cost, gate=...) -> Matching`` (default :func:`pipeline.bim.bim_match` with the
    config's α, ε). ``associator``: ``"mahalanobis"`` (default), ``"cosine"`` or a callable with
    the :mod:`pipeline.association` signature. ``spoof_detector``: optional
    :class:`pipeline.spoofing.SpoofDetector` (or anything with its ``on_beacons``, ``on_epoch``,
    ``is_flagged``, ``flagged``): it sees every received beacon and, after BIM, each epoch; a
    D-ID it flags is kept out of BIM, taken off its track, not fused, and never selected.
    """

    def __init__(self, config: MapperConfig | None = None, features: FeatureSet | None = None,
                 matcher: Matcher | None = None, associator="mahalanobis",
                 initiator: Initiator | None = None, deleter: Deleter | None = None,
                 spoof_detector=None):
        self.config = c = config or MapperConfig()
        self.features = features or FeatureSet.default(
            "mahalanobis" if c.bim_covariance == "full" else "gaussian")
        self.matcher = matcher or (lambda cost, gate=None: bim_match(
            cost, alpha=c.bim_alpha, epsilon=c.bim_epsilon, gate=gate))
        self.associator = _associator(associator)
        self.initiator = initiator or Initiator()
        self.deleter = deleter or Deleter()
        check_spoof_detector(spoof_detector)
        self.spoof_detector = spoof_detector
        self.counters = dict.fromkeys(_COUNTERS, 0)
        bias = GaussMarkovBias(c.gnss_tau) if c.gnss_bias_model else None
        # VD error states: the range's (vd_error_tau) and/or the bearing's (vd_angle_error_tau);
        # with the bearing's alone the range state is there with variance 0
        colour = (None if c.vd_error_tau is None and c.vd_angle_error_tau is None
                  else CorrelatedRangeError(c.vd_error_tau or c.vd_angle_error_tau,
                                            c.vd_angle_error_tau,
                                            c.vd_error_consider and c.vd_error_tau is not None,
                                            c.vd_angle_error_covariance_only))
        analysis = None
        if c.vd_error_analysis:  # the filter without the bearing's states, analysed with them
            # and the range's fast part (its τ: each point's own; a point without one has none)
            analysis = dataclasses.replace(colour, fast_tau=ANALYSIS_FAST_TAU)
            colour = None if c.vd_error_tau is None else CorrelatedRangeError(c.vd_error_tau)
        self.store = TrackStore(
            KalmanBank(ConstantVelocity(c.sigma_a), max_lag=c.beacon_max_lag, bias=bias,
                       colour=colour, analysis=analysis)
            if c.imm is None else IMMBank(c.imm, max_lag=c.beacon_max_lag, bias=bias,
                                          colour=colour, analysis=analysis))
        self.ad_table = ADTable()
        self.vd_updater = VDUpdater(self.associator, c.camera_outlier_dof)
        self.bim = BIMMapper(c, self.features, self.matcher, self.counters)
        self.beacon_fuser = BeaconFuser(c, self.counters)
        self.spoof_veto = None if spoof_detector is None else SpoofVeto(spoof_detector,
                                                                        self.counters)
        self.registration = (None if c.range_scale_tau is None
                             else RangeScaleRegistration(c.range_scale_tau, c.beacon_hz))
        self.t: float | None = None
        self.observer: ObserverState | None = None
        self._own_bias_var, self._own_white = np.zeros(3), np.zeros((3, 3))
        self._tracks: list[Track] = []

    # -- step ---------------------------------------------------------------------------------
    def step(self, t: float, observer: ObserverState, vd_pids: Sequence[VDPID] = (),
             beacons: Sequence[ADPID] = ()) -> list[Track]:
        """Process one epoch at time ``t`` [s]; returns the live tracks (see :class:`Track`).

        ``observer``: own state at ``t`` (world ENU). ``vd_pids``: this epoch's VD P-IDs
        (relative to the observer, measured within ``vd_time_tolerance`` of ``t``).
        ``beacons``: AD P-IDs received since the last step, each with its own time ≤ ``t``.
        Raises :class:`OutOfOrderError` if ``t`` is earlier than the previous step and
        :class:`InputError` for a bad record; either leaves the mapper unchanged.
        """
        c = self.config
        t, vd_pids, beacons = validate_step(t, observer, vd_pids, beacons, self.t,
                                            c.vd_time_tolerance)
        carried = self.store.bank.colour if self.store.coloured else None
        vd, R, R_white, error_var, error_tau = convert_vd(
            vd_pids, t, c.mucm_variant, self.registration, carried, c.vd_error_tau is not None)
        analysis = self.store.bank.analysis
        analysed = None  # the points under the analysis's error model
        if analysis is not None:
            analysed = declared_errors(vd.pids, c.mucm_variant, analysis.layout,
                                       c.vd_error_tau is not None)
        # every check is above: from here on the step changes state
        Rw = self._observe_self(t, observer, R)
        Rw_white = None if R_white is None else R_white + self._own_white
        if analysed is not None:
            analysed = (analysed[0] + self._own_white, *analysed[1:])
        y, o = vd.position, observer.position
        m, track_of = self.vd_updater.associate(self.store, t, y, R, o, self._own_white)
        self._initiate(t, observer, vd, Rw if Rw_white is None else Rw_white, track_of,
                       error_var, error_tau, analysed)
        fresh = self._receive_beacons(t, beacons)
        if self.bim.due(len(vd), len(self.ad_table), bool(fresh)):
            bim_vd = self.bim.vd_view(self.store, t, observer, vd, Rw, m, track_of,
                                      self._own_white)
            self.bim.assign(self.store, bim_vd, self.ad_batch(t, observer), track_of,
                            self.ad, self._own_bias_var)
        if self.spoof_veto is not None:
            fresh = self.spoof_veto.apply(self.store, t, observer, self.ad, c.ad_max_age,
                                          y + o, R, track_of, fresh)
        self.beacon_fuser.fuse(self.store, fresh)
        robust = (np.array([p.source == "camera" for p in vd.pids], bool)
                  if c.camera_outlier_dof is not None else None)
        self.vd_updater.update(self.store, t, m, track_of, y, o,
                               Rw if Rw_white is None else Rw_white, error_var, error_tau,
                               analysed, robust)
        if self.registration is not None and fresh:
            self._register(t, vd_pids, track_of, fresh)
        self.store.coast_to(t)
        self._tracks = self._delete_and_record(t, track_of)
        return self._tracks

    def _observe_self(self, t: float, observer: ObserverState, R: np.ndarray) -> np.ndarray:
        """Take the new time and own state: split the own fix's error (its white part enters
        every VD point's world covariance, returned as ``Rw``; its bias part each mapped D-ID's
        bias state) and let the own bias drift every track's frame since the last step."""
        t_prev = self.t if self.t is not None else t
        self.t, self.observer = t, observer
        if isinstance(self.store.bank, IMMBank):
            self.store.bank.observe_own(t, observer.velocity)
        self._own_bias_var, self._own_white = self.config.gnss_split(observer)
        self.store.drift_own_bias(t - t_prev, self._own_bias_var, self.config.gnss_tau)
        return R + self._own_white if self._own_white.any() else R

    def _initiate(self, t: float, observer: ObserverState, vd: VDBatch, Rw: np.ndarray,
                  track_of: np.ndarray, error_var: np.ndarray | None = None,
                  error_tau: np.ndarray | None = None, analysed=None) -> None:
        """Start a track for every VD point left over by association (``track_of`` −1). With
        VD error states (``Rw`` then white, ``error_var`` (M, m) the points' correlated
        variances Σ_c and ``error_tau`` their correlation times, G the point's
        :func:`~pipeline.kalman.error_jacobian`): the point
        ``z = p + G c`` gives ``P_pp = R + G Σ_c Gᵀ``, ``P_pc = −G Σ_c`` (p = z − G c) and
        ``P_cc = Σ_c``. ``analysed``: the points' ``(R_white, error_var, error_tau)`` under the
        error analysis's model, which starts the analysis covariance the same way."""
        born = self._birth_states(observer, vd, Rw, track_of, error_var, error_tau)
        if born is None:
            return
        new, x0, P0, cv, cross, ct = born
        an = None
        if analysed is not None:
            an = self._birth_states(observer, vd, analysed[0], track_of, *analysed[1:])[2:]
        track_of[new] = self.store.birth(x0, P0, t, cv, cross, ct, an)
        self.counters["births"] += int(new.size)

    def _birth_states(self, observer: ObserverState, vd: VDBatch, Rw: np.ndarray,
                      track_of: np.ndarray, error_var: np.ndarray | None = None,
                      error_tau: np.ndarray | None = None):
        """What :meth:`_initiate` starts: (the left-over points, x0, P0, and with VD error
        states their variances, covariance with the position and correlation times), or
        None when every point found a track."""
        new = np.flatnonzero(track_of < 0)
        if not new.size:
            return None
        rel_v = np.where(np.isnan(vd.velocity[new]), 0.0, vd.velocity[new])
        R0, cv, ct, cross = Rw[new], None, None, None
        if error_var is not None:
            cv, ct = error_var[new], error_tau[new]
            G = error_jacobian(vd.position[new], cv.shape[1])
            GS = G * cv[:, None, :]
            R0 = R0 + GS @ np.swapaxes(G, 1, 2)
            cross = -GS
        x0, P0 = self.initiator.initial(vd.position[new] + observer.position, R0,
                                        rel_v + observer.velocity)
        return new, x0, P0, cv, cross, ct

    def _receive_beacons(self, t: float, beacons: list[ADPID]) -> list[ADPID]:
        """Beacons into the AD table (stale ones counted and dropped), D-IDs silent for
        10 × ``ad_max_age`` forgotten, every beacon shown to the spoof detector (stale ones
        too: a hidden second sender); returns the fresh ones."""
        fresh, stale = self.ad_table.receive(beacons)
        self.counters["stale_beacons"] += stale
        self.ad_table.forget_silent(t, 10 * self.config.ad_max_age)
        if self.spoof_detector is not None:
            self.spoof_detector.on_beacons(t, beacons)
        return fresh

    def _register(self, t, raw_pids, track_of, fresh) -> None:
        """Each fresh beacon with an RSSI range whose D-ID's track got a range-biased VD point
        this step: one comparison for :class:`~pipeline.range_scale.RangeScaleRegistration`
        (the uncorrected VD range against the RSSI range)."""
        point_of = {int(r): i for i, r in enumerate(track_of)}
        row_of = self.store.holders()
        for b in fresh:
            i = point_of.get(row_of.get(b.d_id, -1))
            if i is None or b.rssi_range is None or b.rssi_range_sigma is None or \
                    not b.rssi_range > 0:
                continue
            p = raw_pids[i]
            if p.polar is not None and p.polar.range_bias_sigma is not None:
                self.registration.update(p.polar, p.source, t, b.rssi_range,
                                         b.rssi_range_sigma / b.rssi_range)

    def _delete_and_record(self, t: float, track_of: np.ndarray) -> list[Track]:
        """Remove the tracks the :class:`Deleter` lets go; the survivors' records."""
        vd_index = np.full(len(self.store), -1, np.int64)
        vd_index[track_of] = np.arange(len(track_of))
        keep = self.deleter.keep(t, self.store.last_vd_t)
        if not keep.all():
            self.counters["deaths"] += int((~keep).sum())
            self.store.remove(keep)
            vd_index = vd_index[keep]
        return self.store.records(vd_index)

    # -- state (the track store's and the AD table's) -----------------------------------------
    @property
    def bank(self) -> KalmanBank:
        return self.store.bank

    @property
    def p_ids(self) -> np.ndarray:
        return self.store.p_ids

    @property
    def d_ids(self) -> list[str | None]:
        return self.store.d_ids

    @property
    def last_vd_t(self) -> np.ndarray:
        return self.store.last_vd_t

    @property
    def last_cost(self) -> np.ndarray:
        return self.store.last_cost

    @property
    def hits(self) -> np.ndarray:
        return self.store.hits

    @property
    def _next_id(self) -> int:
        return self.store.next_id

    @property
    def ad(self) -> dict[str, ADPID]:
        """The AD table: {D-ID: latest beacon}."""
        return self.ad_table.latest

    @property
    def own_bias_var(self) -> np.ndarray:
        """(3,) [m²] the bias part of the own fix's error at the last step (per axis): what a
        beacon's position, not in the frame of the own earlier fixes as the tracks are, is
        uncertain by beside its sender's error."""
        return self._own_bias_var

    def ad_only(self, t: float) -> list[ADPID]:
        """The neighbours this mapper only hears: the latest beacon of each D-ID no track
        holds, younger than ``ad_max_age`` at ``t`` [s], with a velocity and not flagged by
        the spoof detector (the AD table's order). An EC sender can judge them by their beacon
        (its whole GNSS error, no VD to sharpen it)."""
        held = {tr.d_id for tr in self._tracks if tr.d_id is not None}
        sd = self.spoof_detector
        return [b for d, b in self.ad.items() if d not in held and b.velocity is not None
                and t - b.t <= self.config.ad_max_age
                and (sd is None or not sd.is_flagged(d))]

    def ad_batch(self, t: float, observer: ObserverState) -> ADBatch:
        """The AD table as an :class:`ADBatch` at time ``t`` [s], relative to ``observer``:
        entries younger than ``ad_max_age``, extrapolated with their velocity (without the
        D-IDs the spoof detector flags: they never enter the D-ID ⇄ P-ID table)."""
        sd = self.spoof_detector
        return self.ad_table.batch(t, observer, self.config.ad_max_age,
                                   None if sd is None else sd.is_flagged)

    # -- queries ------------------------------------------------------------------------------
    @property
    def tracks(self) -> list[Track]:
        """The live tracks after the last step."""
        return self._tracks

    def d_id_of(self, p_id: int) -> str | None:
        """The D-ID mapped to track ``p_id`` (None: not mapped yet or no such track)."""
        for tr in self._tracks:
            if tr.p_id == p_id:
                return tr.d_id
        return None

    def p_id_of(self, d_id: str) -> int | None:
        """The track (P-ID) that holds ``d_id``, or None."""
        for tr in self._tracks:
            if tr.d_id == d_id:
                return tr.p_id
        return None

    def select(self, predicate: Callable[[Track, ObserverState], bool]) -> list[str]:
        """D-IDs of mapped tracks for which ``predicate(track, observer)`` is true (the EC
        service's receivers). Predicates: :func:`within`, :func:`behind`, :func:`approaching`,
        combined with :func:`all_of` (:mod:`pipeline.ec`)."""
        if self.observer is None:
            return []
        sd = self.spoof_detector
        return [tr.d_id for tr in self._tracks
                if tr.d_id is not None and (sd is None or not sd.is_flagged(tr.d_id))
                and predicate(tr, self.observer)]
