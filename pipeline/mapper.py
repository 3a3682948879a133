r"""The DPI-Mapping tracker: the D-ID ⇄ P-ID table the EC service queries (paper §II-B, §III).

Composed of swappable parts (Stone Soup style): a :class:`~pipeline.features.FeatureSet` and a
weight rule (similarity), a matcher ``(cost, gate) -> Matching`` (BIM by default), the MUCM
conversion variant, a :class:`~pipeline.kalman.KalmanBank` (CV model), an associator
(:mod:`pipeline.association`), :class:`Initiator` and :class:`Deleter`.

One :meth:`DPIMapper.step` at time ``t`` with the observer's own state and this epoch's VD P-IDs
and received beacons:

1. VD P-IDs → relative points ``y`` (M, 3) and covariances (MUCM for polar measurements).
   Ranges that declare a correlated bias (``polar.range_bias_sigma``, a camera's box-size range)
   are first divided by their source's registered scale (:mod:`pipeline.range_scale`, learned
   from the mapped D-IDs' RSSI ranges after step 4; ``range_scale_tau=None`` turns it off).
2. Each track is predicted to ``t`` and the VD points are associated with the predictions
   (the associator); a VD point left over starts a track (its **P-ID**, an int that stays with
   it); the track's state is world ENU (observer position added), so relative and absolute
   frames never mix.
3. Beacons update the AD table (the latest AD P-ID per D-ID; an older beacon than the one held
   is dropped and counted). **BIM runs only when new beacons arrived** (the paper's framework;
   ``bim_every_epoch=True`` runs it every epoch): this epoch's VD P-IDs against every AD P-ID
   younger than ``ad_max_age``, extrapolated to ``t`` with its velocity (covariance grown by
   ``τ²·velocity_cov``). Cost ``1/s`` from the dynamic-weight similarity; each matched pair gives
   the measurement's track that D-ID (taken from any other track holding it).
4. Beacons of mapped D-IDs are fused into their tracks at their own time stamps (prediction
   between beacons: the paper's Asynchrony), then the VD points at ``t``. A beacon whose NIS
   exceeds the χ²₃ quantile ``beacon_gate_probability`` is not fused (counted): a wrong mapping
   must not pull the track. A beacon older than its track's state (e.g. the track was born at
   ``t`` from this epoch's VD point, or the beacon arrived late) is fused out of sequence by
   retrodiction if at most ``beacon_max_lag`` older (``counters["late_beacons"]``), else
   dropped (``counters["late_beacons_dropped"]``); see :mod:`pipeline.kalman`.
5. :class:`Deleter`: a track dies when it had no VD point for ``max_coast`` seconds.

VD P-IDs must be stamped within ``vd_time_tolerance`` of ``t`` (else :class:`InputError`).

Own position and GNSS bias
--------------------------
The observer's position is its own GNSS fix, with error ``e_o = b_o + w_o`` (a slowly varying
bias and white noise, :class:`ObserverState` ``position_cov`` and its split); a beacon's is
``e_s = b_s + w_s``. Each track's state is kept in the frame of the observer's fix,
``q = p + b_o`` (= world ENU when the own position is exact), so a VD point ``y + o`` measures
``q`` with the white covariance ``R + Σ_wo``; association runs in the observer-relative frame
(predicted ``x̂ − o``, ``S = H P Hᵀ + R + Σ_wo``), and births start with ``R + Σ_wo``.
A beacon measures ``q + β + w_s`` with ``β = b_s − b_o``: with ``gnss_bias_model`` each track
carries β as a 3-state first-order Gauss–Markov process (τ = ``gnss_tau``), restarted at 0 with
variance ``σ_bs² + σ_bo²`` whenever the track's D-ID changes, estimated jointly with the track
(:class:`~pipeline.kalman.GaussMarkovBias`); the beacon's white part is its R. Relative
quantities (what the EC predicates use: ``track − observer``) are then right, and a world
position is off by the own bias ``b_o``, which one observer cannot separate. Approximations:
``b_o`` is common to every track and ``w_o`` to every VD point of an epoch; both are treated
per track (cross-track correlation neglected), and β is modelled as one Gauss–Markov process
with the config's τ. Without ``gnss_bias_model`` GNSS errors are fused as white (R = the whole
``position_cov``, the own one added to VD in full).

Outputs: :class:`Track` records; queries :meth:`d_id_of`, :meth:`p_id_of`, :meth:`select`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from scipy.stats import chi2

from ._checks import check_covariance
from .assignment import Matching
from .association import CosineAssociator, MahalanobisAssociator
from .bim import bim_match
from .errors import InputError, OutOfOrderError
from .features import ADBatch, FeatureSet, VDBatch
from .kalman import (
    H_BEACON_POSITION,
    H_BEACON_STATE,
    H_POSITION,
    H_STATE,
    H_VD_BIASED,
    ConstantVelocity,
    GaussMarkovBias,
    KalmanBank,
    update,
)
from .mucm import convert
from .pids import ADPID, VDPID, ObserverState
from .range_scale import RangeScaleRegistration
from .similarity import cost_matrix, feature_weights

Matcher = Callable[..., Matching]


class Track(NamedTuple):
    """One neighbour seen in VD. ``p_id`` (int, stable), ``d_id`` (str or None yet), time ``t``
    [s], state ``x`` (6,) world ENU [m, m/s] and ``P`` (6, 6), ``last_match_cost`` (BIM cost of
    its D-ID, dimensionless, nan if never matched), ``vd_index`` (index into this step's VD
    P-IDs that updated it, or None), ``hits`` (VD updates so far). Immutable (a NamedTuple:
    140 of them are made every epoch)."""

    p_id: int
    d_id: str | None
    t: float
    x: np.ndarray
    P: np.ndarray
    last_match_cost: float
    vd_index: int | None
    hits: int

    @property
    def position(self) -> np.ndarray:
        return self.x[:3]

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:]


@dataclasses.dataclass(frozen=True)
class Initiator:
    """Birth: a VD point not associated with any track starts one at its position; velocity =
    the observer's plus the measured relative velocity if any, std ``sigma_v0`` [m/s] per axis
    (default 10 m/s, an assumption: about half the swarm's top speed)."""

    sigma_v0: float = 10.0

    def initial(self, z_abs, R, v_abs):
        """x0 (M, 6), P0 (M, 6, 6) from points (M, 3), covariances (M, 3, 3), velocities (M, 3)."""
        m = z_abs.shape[0]
        P0 = np.zeros((m, 6, 6))
        P0[:, :3, :3] = R
        P0[:, 3:, 3:] = self.sigma_v0**2 * np.eye(3)
        return np.hstack([z_abs, v_abs]), P0


@dataclasses.dataclass(frozen=True)
class Deleter:
    """Death: a track without a VD point for longer than ``max_coast`` [s] (default 1 s, an
    assumption: ten missed camera frames at 10 Hz) is removed."""

    max_coast: float = 1.0

    def keep(self, t: float, last_vd_t: np.ndarray) -> np.ndarray:
        return (t - last_vd_t) <= self.max_coast


@dataclasses.dataclass
class MapperConfig:
    """Parameters of :class:`DPIMapper` (defaults are the paper's where it gives them).

    ``bim_alpha``, ``bim_epsilon``: BIM α = 1, ε = 0.02 (paper §IV-B). ``match_gate``: cost above
    which a VD/AD pair is not mapped (dimensionless; 50 = the similarity below 0.02, an
    assumption). ``weight_rule``: ``"paper"`` or ``"distinct"`` (:mod:`pipeline.similarity`).
    ``mucm_variant``: see :func:`pipeline.mucm.convert`. ``ad_max_age`` [s]: AD P-IDs older than
    this are not matched (3 s, assumption: three missed 1 Hz beacons).
    ``beacon_gate_probability``: χ² gate of beacon fusion. ``sigma_a`` [m/s²]: CV model.
    ``bim_input``: what stands for a VD P-ID's position and velocity in BIM — ``"measurement"``
    (the paper: this epoch's converted point, velocity only if the sensor measured it) or
    ``"track"`` (default, chosen by measurement: the track's VD-updated estimate at ``t``, its
    position and velocity with their covariances; it carries earlier beacons of its D-ID too).

    GNSS error model (module docstring, "Own position and GNSS bias"): ``gnss_bias_model``
    (default True) estimates a Gauss–Markov bias per mapped D-ID jointly with its track;
    ``gnss_tau`` [s], ``gnss_bias_sigma`` and ``gnss_white_sigma`` (E, N, U) [m] describe a GNSS
    fix whose record does not give its own ``bias_sigma``/``white_sigma``: its ``position_cov``
    is split per axis in the ratio bias² : white². Defaults = the testbed's standalone GNSS
    (``testbed.sensing.gnss.GnssErrorModel``, standalone: bias 1.5 m horizontal, 3.0 m vertical per
    axis,
    τ = 300 s, white 0.3 m / 0.5 m). ``beacon_max_lag`` [s]: a beacon older than its track's
    state by at most this is fused out of sequence (retrodiction, :mod:`pipeline.kalman`),
    older ones are dropped (1 s, an assumption: one beacon period). ``vd_time_tolerance`` [s]:
    the largest |VDPID.t − t| accepted; a VD point is used as measured at ``t`` (5 ms: at a
    40 m/s closing speed the position error stays below the radar's σ_r = 0.2 m).

    ``range_scale_tau`` [s]: time constant of the range-scale registration of biased VD range
    sensors against RSSI (:mod:`pipeline.range_scale`; None: off, a VD point's correlated range
    error is then white noise in its σ_r). Default 10 s, an ASSUMPTION from the geometry it
    stands for: the box-size shape factor changes with the view direction and the target's
    attitude, and in the paper's scenario the line of sight turns by ≈ 30° in elevation over
    the 10 s flight. Only VD P-IDs that declare ``polar.range_bias_sigma`` are affected.

    ``bim_position_gate``: None (default: no gate, the paper's BIM) or a probability ``p``: a
    VD/AD pair whose position difference ``Δ`` is implausible, ``|Δ|² / (σ²_vd + σ²_ad) >
    χ²₃⁻¹(p)`` (σ² the per-axis position variances BIM's position feature uses, the AD's with
    its GNSS error, extrapolation and the own fix's), is not offered to BIM (standard
    validation gating before assignment: Bar-Shalom, Willett & Tian, *Tracking and Data
    Fusion*, 2011, §3.2). The similarity alone does not keep such pairs out when the dynamic
    weights give the position feature ~0 weight (the paper's weight rule does so whenever every
    VD P-ID's position differs from all others).
    """

    bim_alpha: float = 1.0
    bim_epsilon: float = 0.02
    match_gate: float = 50.0
    weight_rule: str = "paper"
    mucm_variant: str = "mucm"
    ad_max_age: float = 3.0
    beacon_gate_probability: float = 0.9999
    sigma_a: float = 2.0
    bim_every_epoch: bool = False
    bim_input: str = "track"
    gnss_bias_model: bool = True
    gnss_tau: float = 300.0
    gnss_bias_sigma: tuple[float, float, float] = (1.5, 1.5, 3.0)
    gnss_white_sigma: tuple[float, float, float] = (0.3, 0.3, 0.5)
    beacon_max_lag: float = 1.0
    vd_time_tolerance: float = 0.005
    bim_position_gate: float | None = None
    range_scale_tau: float | None = 10.0

    def __post_init__(self):
        if self.bim_input not in ("track", "measurement"):
            raise InputError(f"bim_input: 'track' or 'measurement', not {self.bim_input!r}")
        g = self.bim_position_gate
        if g is not None and not (isinstance(g, (int, float)) and 0 < g < 1):
            raise InputError(f"bim_position_gate: None or a probability in (0, 1), got {g!r}")
        st = self.range_scale_tau
        if st is not None and not (isinstance(st, (int, float)) and np.isfinite(st) and st > 0):
            raise InputError(f"range_scale_tau: None or a finite number > 0 [s], got {st!r}")
        for name in ("gnss_tau", "beacon_max_lag", "vd_time_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0) or (
                    name == "gnss_tau" and v <= 0):
                bound = "> 0" if name == "gnss_tau" else ">= 0"
                raise InputError(f"{name}: must be a finite number {bound}, got {v!r}")
        for name in ("gnss_bias_sigma", "gnss_white_sigma"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or not np.isfinite(v).all() or (v < 0).any():
                raise InputError(f"{name}: three finite stds >= 0 (E, N, U) [m], got "
                                 f"{getattr(self, name)!r}")
        b2, w2 = np.square(self.gnss_bias_sigma), np.square(self.gnss_white_sigma)
        self._bias_fraction = np.divide(b2, b2 + w2, out=np.zeros(3), where=b2 + w2 > 0)

    def gnss_split(self, record) -> tuple[np.ndarray, np.ndarray]:
        """``(bias_var (3,) [m²], white_cov (3, 3) [m²])`` of a GNSS fix: an
        :class:`ADPID` (its ``position_cov``) or an :class:`ObserverState`. The record's own
        ``bias_sigma``/``white_sigma`` where given, else ``position_cov`` split per axis by the
        config's bias² : white² ratio (white = D cov D with D = diag(√(1 − f)), bias variance
        f·diag(cov)); without the bias model everything is white."""
        cov = record.position_cov
        if not self.gnss_bias_model:
            return np.zeros(3), cov
        if record.bias_sigma is not None:
            return record.bias_sigma**2, np.diag(record.white_sigma**2)
        f = self._bias_fraction
        d = np.sqrt(1.0 - f)
        return f * np.diagonal(cov), d[:, None] * cov * d[None, :]


def vd_batch(pids: Sequence[VDPID], variant: str = "mucm"):
    """VD records → (:class:`VDBatch`, R (K, 3, 3)), positions relative [m]. A polar
    measurement's correlated range error (``range_bias_sigma``) enters R as white
    (:attr:`~pipeline.pids.PolarMeasurement.total_sigma_r`)."""
    k = len(pids)
    pos = np.empty((k, 3))
    R = np.empty((k, 3, 3))
    polar = [i for i, p in enumerate(pids) if p.polar is not None]
    if polar:
        pm = np.array([[pids[i].polar.r, pids[i].polar.theta, pids[i].polar.phi,
                        pids[i].polar.total_sigma_r, pids[i].polar.sigma_theta,
                        pids[i].polar.sigma_phi] for i in polar])
        pos[polar], R[polar] = convert(*pm.T, variant=variant)
    for i, p in enumerate(pids):
        if p.polar is None:
            pos[i], R[i] = p.position, p.position_cov
    vel = np.full((k, 3), np.nan)
    vvar = np.zeros(k)
    for i, p in enumerate(pids):
        if p.velocity is not None:
            vel[i] = p.velocity
            vvar[i] = np.trace(p.velocity_cov) / 3
    batch = VDBatch(pos, np.trace(R, axis1=1, axis2=2) / 3, vel, vvar,
                    [p.wing_type for p in pids], np.array([p.wing_confidence for p in pids]),
                    [p.colour for p in pids], np.array([p.colour_confidence for p in pids]),
                    pids)
    return batch, R


class DPIMapper:
    """D-ID ⇄ P-ID mapping for one observer. See the module docstring for the step.

    ``features``: a :class:`FeatureSet` (default: position, velocity, wing type, colour).
    ``matcher``: ``f(cost, gate=...) -> Matching`` (default :func:`pipeline.bim.bim_match` with the
    config's α, ε). ``associator``: ``"mahalanobis"`` (default), ``"cosine"`` or a callable with
    the :mod:`pipeline.association` signature. ``spoof_detector``: optional
    :class:`pipeline.spoofing.SpoofDetector` (or anything with its ``on_beacons``, ``on_epoch``,
    ``is_flagged``, ``flagged``): it sees every accepted beacon and, after BIM, each epoch; a
    D-ID it flags is kept out of BIM, taken off its track, not fused, and never selected.
    """

    def __init__(self, config: MapperConfig | None = None, features: FeatureSet | None = None,
                 matcher: Matcher | None = None, associator="mahalanobis",
                 initiator: Initiator | None = None, deleter: Deleter | None = None,
                 spoof_detector=None):
        self.config = config or MapperConfig()
        c = self.config
        self.features = features or FeatureSet.default()
        self.matcher = matcher or (lambda cost, gate=None: bim_match(
            cost, alpha=c.bim_alpha, epsilon=c.bim_epsilon, gate=gate))
        if associator == "mahalanobis":
            associator = MahalanobisAssociator()
        elif associator == "cosine":
            associator = CosineAssociator()
        elif not callable(associator):
            raise InputError(f"associator: 'mahalanobis', 'cosine' or a callable, not "
                             f"{associator!r}")
        self.associator = associator
        self.initiator = initiator or Initiator()
        self.deleter = deleter or Deleter()
        for name in ("on_beacons", "on_epoch", "is_flagged", "flagged"):
            if spoof_detector is not None and not hasattr(spoof_detector, name):
                raise InputError(f"spoof_detector: needs {name} (see pipeline.spoofing)")
        self.spoof_detector = spoof_detector
        self.bank = KalmanBank(ConstantVelocity(c.sigma_a), max_lag=c.beacon_max_lag,
                               bias=GaussMarkovBias(c.gnss_tau) if c.gnss_bias_model else None)
        self._H_vd = H_VD_BIASED if c.gnss_bias_model else H_POSITION
        self._beacon_gate = float(chi2.ppf(c.beacon_gate_probability, 3))
        self._bim_gate = (None if c.bim_position_gate is None
                          else float(chi2.ppf(c.bim_position_gate, 3)))
        self.p_ids = np.zeros(0, np.int64)
        self.d_ids: list[str | None] = []
        self.last_vd_t = np.zeros(0)
        self.last_cost = np.zeros(0)
        self.hits = np.zeros(0, np.int64)
        self.ad: dict[str, ADPID] = {}
        self._ad_rows: dict[str, tuple] = {}  # per D-ID: (t, position, var, velocity, var)
        self.t: float | None = None
        self.observer: ObserverState | None = None
        self._next_id = 0
        self.counters = {"stale_beacons": 0, "gated_beacons": 0, "bim_runs": 0, "births": 0,
                         "deaths": 0, "spoof_unmapped": 0, "spoof_vetoed": 0,
                         "spoof_beacons": 0, "late_beacons": 0, "late_beacons_dropped": 0,
                         "bim_gated_pairs": 0}
        self._tracks: list[Track] = []
        self.registration = (None if c.range_scale_tau is None
                             else RangeScaleRegistration(c.range_scale_tau))

    # -- step ---------------------------------------------------------------------------------
    def step(self, t: float, observer: ObserverState, vd_pids: Sequence[VDPID] = (),
             beacons: Sequence[ADPID] = ()) -> list[Track]:
        """Process one epoch at time ``t`` [s]; returns the live tracks (see :class:`Track`).

        ``observer``: own state at ``t`` (world ENU). ``vd_pids``: this epoch's VD P-IDs
        (relative to the observer, measured at ``t``). ``beacons``: AD P-IDs received since the
        last step, each with its own time ≤ ``t``. Raises :class:`OutOfOrderError` if ``t`` is
        earlier than the previous step and :class:`InputError` for a beacon from the future.
        """
        t = float(t)
        if not np.isfinite(t):
            raise InputError("t: must be finite")
        if not isinstance(observer, ObserverState):
            raise InputError(f"observer: expected an ObserverState, got {type(observer).__name__}")
        if self.t is not None and t < self.t:
            raise OutOfOrderError(f"step at t={t} s after a step at t={self.t} s")
        vd_pids, beacons = list(vd_pids), list(beacons)
        tol = self.config.vd_time_tolerance
        for p in vd_pids:
            if not isinstance(p, VDPID):
                raise InputError(f"vd_pids: expected VDPID records, got {type(p).__name__}")
            if abs(p.t - t) > tol:
                raise InputError(f"vd_pids: a VD P-ID at t={p.t} s is {p.t - t:+.4g} s off the "
                                 f"step time {t} s (tolerance vd_time_tolerance = {tol} s)")
        for b in beacons:
            if not isinstance(b, ADPID):
                raise InputError(f"beacons: expected ADPID records, got {type(b).__name__}")
            if b.t > t + 1e-9:
                raise InputError(f"beacon {b.d_id!r} at t={b.t} s is after the step time {t} s")
        raw_pids = vd_pids
        if self.registration is not None:  # range scale of biased VD sources (no state change)
            vd_pids = self.registration.correct(vd_pids, t)
        vd, R = vd_batch(vd_pids, self.config.mucm_variant)
        if not (np.isfinite(vd.position).all() and np.isfinite(R).all()):
            raise InputError("vd_pids: a measurement converts to a non-finite point or "
                             "covariance (magnitudes beyond float range)")
        if len(vd):  # e.g. all σ = 0: round-off makes R indefinite, S could not be inverted
            check_covariance("vd_pids (converted position covariance)", R, 3)
        # every check is above: from here on the step changes state
        t_prev = self.t if self.t is not None else t
        self.t, self.observer = t, observer
        o = observer.position
        y = vd.position
        # own position error: the white part enters every VD point's world covariance, the bias
        # part each mapped D-ID's bias state (module docstring, "Own position and GNSS bias")
        self._obs_bias_var, obs_white = self.config.gnss_split(observer)
        self._obs_white = obs_white
        Rw = R + obs_white if obs_white.any() else R
        self._own_bias_drift(t - t_prev)

        # 2. association in the observer-relative frame: h = x̂ − o, S = H P Hᵀ + R + Σ_obs
        n = len(self.bank)
        idx_all = np.arange(n)
        if n and len(vd):
            xp, Pp = self.bank.predicted(idx_all, t)
            m = self.associator(y, R, xp[:, :3] - o, Pp[:, :3, :3] + obs_white)
        else:
            m = Matching(np.zeros(0, np.intp), np.zeros(0, np.intp))
        track_of = np.full(len(vd), -1, np.int64)
        track_of[m.rows] = m.cols
        new = np.flatnonzero(track_of < 0)
        if new.size:
            rel_v = np.where(np.isnan(vd.velocity[new]), 0.0, vd.velocity[new])
            x0, P0 = self.initiator.initial(y[new] + o, Rw[new], rel_v + observer.velocity)
            self.bank.add(x0, P0, np.full(new.size, t))
            ids = np.arange(self._next_id, self._next_id + new.size)
            self._next_id += new.size
            self.p_ids = np.concatenate([self.p_ids, ids])
            self.d_ids.extend([None] * new.size)
            self.last_vd_t = np.concatenate([self.last_vd_t, np.full(new.size, t)])
            self.last_cost = np.concatenate([self.last_cost, np.full(new.size, np.nan)])
            self.hits = np.concatenate([self.hits, np.ones(new.size, np.int64)])
            track_of[new] = np.arange(n, n + new.size)
            self.counters["births"] += int(new.size)

        # 3. AD table and BIM
        fresh = []
        for b in beacons:
            held = self.ad.get(b.d_id)
            if held is not None and b.t <= held.t:
                self.counters["stale_beacons"] += 1
                continue
            self.ad[b.d_id] = b
            has_v = b.velocity is not None
            pc, vc = b.position_cov, b.velocity_cov  # mean variances (trace / 3), per beacon
            self._ad_rows[b.d_id] = (
                b.t, b.position, (pc[0, 0] + pc[1, 1] + pc[2, 2]) / 3,
                b.velocity if has_v else np.full(3, np.nan),
                (vc[0, 0] + vc[1, 1] + vc[2, 2]) / 3 if has_v else 0.0)
            fresh.append(b)
        for d in [d for d, b in self.ad.items() if t - b.t > 10 * self.config.ad_max_age]:
            del self.ad[d], self._ad_rows[d]  # forget D-IDs silent for 10 × ad_max_age
        sd = self.spoof_detector
        if sd is not None:
            sd.on_beacons(t, beacons)  # stale ones too: a hidden second sender
        if len(vd) and self.ad and (fresh or self.config.bim_every_epoch):
            bim_vd = vd
            if self.config.bim_input == "track":
                bim_vd = self._track_view(t, observer, vd, Rw, m, track_of)
            self._run_bim(t, observer, bim_vd, track_of)
        if sd is not None:
            fresh = self._consult_spoof_detector(t, observer, y + o, R, track_of, fresh)

        # 4. beacon fusion (own time stamps), then VD at t
        self._fuse_beacons(fresh)
        old = track_of[m.rows] if m.rows.size else np.zeros(0, np.int64)
        if old.size:
            self.bank.update(old, np.full(old.size, t), y[m.rows] + o, Rw[m.rows], self._H_vd,
                             check=False)
            self.hits[old] += 1
        self.last_vd_t[track_of] = t
        if self.registration is not None and fresh:
            self._register(t, raw_pids, track_of, fresh)
        coasting = np.flatnonzero(self.bank.t < t)  # the others are at t already
        if coasting.size:
            self.bank.predict_to(coasting, t)

        # 5. deaths
        keep = self.deleter.keep(t, self.last_vd_t)
        vd_index = np.full(len(self.bank), -1, np.int64)
        vd_index[track_of] = np.arange(len(vd))
        if not keep.all():
            self.counters["deaths"] += int((~keep).sum())
            self.bank.remove(keep)
            self.p_ids, self.last_vd_t = self.p_ids[keep], self.last_vd_t[keep]
            self.last_cost, self.hits = self.last_cost[keep], self.hits[keep]
            self.d_ids = [d for d, k in zip(self.d_ids, keep, strict=True) if k]
            vd_index = vd_index[keep]
        # records must not see later steps (copies; the bias states are not part of a Track)
        xs, Ps = self.bank.x[:, :6].copy(), self.bank.P[:, :6, :6].copy()
        self._tracks = [
            Track(int(self.p_ids[k]), self.d_ids[k], float(self.bank.t[k]), xs[k], Ps[k],
                  float(self.last_cost[k]),
                  None if vd_index[k] < 0 else int(vd_index[k]), int(self.hits[k]))
            for k in range(len(self.bank))
        ]
        return self._tracks

    def _register(self, t, raw_pids, track_of, fresh) -> None:
        """Each fresh beacon with an RSSI range whose D-ID's track got a range-biased VD point
        this step: one comparison for :class:`~pipeline.range_scale.RangeScaleRegistration`
        (the uncorrected VD range against the RSSI range)."""
        point_of = {int(r): i for i, r in enumerate(track_of)}
        row_of = {d: k for k, d in enumerate(self.d_ids) if d is not None}
        for b in fresh:
            i = point_of.get(row_of.get(b.d_id, -1))
            if i is None or b.rssi_range is None or b.rssi_range_sigma is None or \
                    not b.rssi_range > 0:
                continue
            p = raw_pids[i]
            if p.polar is not None and p.polar.range_bias_sigma is not None:
                self.registration.update(p.polar, p.source, t, b.rssi_range,
                                         b.rssi_range_sigma / b.rssi_range)

    def _own_bias_drift(self, dt: float) -> None:
        """The own bias moves the frame of every track: over ``dt`` [s] ``b_o`` changes by a
        Gauss–Markov increment of variance ``(1 − e^{−2dt/τ}) σ_bo²`` that adds to ``q`` and
        subtracts from ``β`` (module docstring)."""
        if self.bank.bias is None or not len(self.bank) or not dt > 0 or \
                not self._obs_bias_var.any():
            return
        d = -np.expm1(-2.0 * dt / self.config.gnss_tau) * self._obs_bias_var
        D = np.diag(d)
        P = self.bank.P
        P[:, :3, :3] += D
        P[:, 6:, 6:] += D
        P[:, :3, 6:] -= D
        P[:, 6:, :3] -= D

    def _consult_spoof_detector(self, t, observer, z_abs, R, track_of, fresh) -> list:
        """Hand the detector this epoch (claims, VD points, mapping, track positions), take
        every flagged or vetoed D-ID off its track and drop flagged D-IDs' beacons from
        fusion."""
        sd = self.spoof_detector
        row_vd = {int(r): i for i, r in enumerate(track_of)}
        mapped = {d: row_vd[k] for k, d in enumerate(self.d_ids)
                  if d is not None and k in row_vd}
        xs, _ = self.bank.predicted(np.arange(len(self.bank)), t)
        sd.on_epoch(t, observer, self.ad, self.config.ad_max_age, z_abs, R, mapped, xs[:, :3])
        vetoed = getattr(sd, "vetoed", ())
        for k, d in enumerate(self.d_ids):
            if d is not None and (sd.is_flagged(d) or d in vetoed):
                self.d_ids[k] = None
                self.last_cost[k] = np.nan
                self.counters["spoof_unmapped" if sd.is_flagged(d) else "spoof_vetoed"] += 1
        kept = [b for b in fresh if not sd.is_flagged(b.d_id)]
        self.counters["spoof_beacons"] += len(fresh) - len(kept)
        return kept

    def _track_view(self, t, observer, vd: VDBatch, R, m: Matching, track_of) -> VDBatch:
        """``vd`` with position/velocity replaced by each measurement's track estimate at t."""
        xs, Ps = self.bank.predicted(track_of, t)
        if m.rows.size:
            xs[m.rows], Ps[m.rows], _, _ = update(xs[m.rows], Ps[m.rows],
                                                  vd.position[m.rows] + observer.position,
                                                  R[m.rows], self._H_vd)
        # relative to the measured own position: its white error adds to the variance
        return dataclasses.replace(
            vd, position=xs[:, :3] - observer.position,
            position_var=np.trace(Ps[:, :3, :3], axis1=1, axis2=2) / 3
            + np.trace(self._obs_white) / 3,
            velocity=xs[:, 3:6] - observer.velocity,
            velocity_var=np.trace(Ps[:, 3:6, 3:6], axis1=1, axis2=2) / 3)

    def ad_batch(self, t: float, observer: ObserverState) -> ADBatch:
        """The AD table as an :class:`ADBatch` at time ``t`` [s], relative to ``observer``:
        entries younger than ``ad_max_age``, extrapolated with their velocity (without the
        D-IDs the spoof detector flags: they never enter the D-ID ⇄ P-ID table). The position
        variance includes the observer's own (``observer.position_cov``): the AD P-ID is made
        relative by subtracting the measured own position."""
        c = self.config
        sd = self.spoof_detector
        live = [b for b in self.ad.values() if t - b.t <= c.ad_max_age
                and (sd is None or not sd.is_flagged(b.d_id))]
        if not live:
            e = np.zeros((0, 3))
            return ADBatch(e, np.zeros(0), e, np.zeros(0), [], [], [], [])
        rows = [self._ad_rows[b.d_id] for b in live]
        tb, pos, pvar, vel, vvar = (np.array(x) for x in zip(*rows, strict=True))
        tau = t - tb
        has_v = ~np.isnan(vel[:, 0])
        pos = pos + np.where(has_v, tau, 0.0)[:, None] * np.nan_to_num(vel)
        pvar = pvar + np.where(has_v, tau**2 * vvar, 0.0) + np.trace(observer.position_cov) / 3
        return ADBatch(pos - observer.position, pvar, vel - observer.velocity, vvar,
                       [b.airframe for b in live], [b.colour for b in live],
                       [b.d_id for b in live], live)

    def _run_bim(self, t, observer, vd: VDBatch, track_of: np.ndarray) -> None:
        ad = self.ad_batch(t, observer)
        if len(ad) == 0:
            return
        self.counters["bim_runs"] += 1
        w = feature_weights(self.features.vd_vd(vd), self.config.weight_rule)
        cost = cost_matrix(self.features.vd_ad(vd, ad), w)
        if self._bim_gate is not None:
            d = vd.position[:, None, :] - ad.position[None, :, :]
            var = vd.position_var[:, None] + ad.position_var[None, :]
            out = np.einsum("ijk,ijk->ij", d, d) > self._bim_gate * var
            if out.any():
                cost = np.where(out, np.inf, cost)
                self.counters["bim_gated_pairs"] += int(out.sum())
        m = self.matcher(cost, gate=self.config.match_gate)
        holder = {d: k for k, d in enumerate(self.d_ids) if d is not None}
        renewed: dict[int, str] = {}
        for i, j in zip(m.rows, m.cols, strict=True):
            row = int(track_of[i])
            d = ad.d_ids[j]
            prev = holder.get(d)
            if prev is not None and prev != row:
                self.d_ids[prev] = None
            old = self.d_ids[row]
            if old is not None and holder.get(old) == row:
                del holder[old]
            if old != d:
                renewed[row] = d
            self.d_ids[row] = d
            holder[d] = row
            self.last_cost[row] = cost[i, j]
        if renewed and self.bank.bias is not None:
            # a new sender: its bias (minus the observer's, module docstring) starts unknown
            rows = np.fromiter(renewed, np.intp, len(renewed))
            var = np.array([self.config.gnss_split(self.ad[d])[0] for d in renewed.values()])
            self.bank.reset_bias(rows, var + self._obs_bias_var)

    def _fuse_beacons(self, fresh: Sequence[ADPID]) -> None:
        if not fresh:
            return
        row_of = {d: k for k, d in enumerate(self.d_ids) if d is not None}
        for with_vel in (False, True):
            sel = [(row_of[b.d_id], b) for b in fresh
                   if b.d_id in row_of and (b.velocity is not None) == with_vel]
            if not sel:
                continue
            rows = np.array([r for r, _ in sel], np.intp)
            tb = np.array([b.t for _, b in sel])
            biased = self.bank.bias is not None
            if with_vel:
                H = H_BEACON_STATE if biased else H_STATE
                z = np.array([np.r_[b.position, b.velocity] for _, b in sel])
                Rb = np.zeros((len(sel), 6, 6))
                for k, (_, b) in enumerate(sel):
                    Rb[k, :3, :3] = self.config.gnss_split(b)[1]
                    Rb[k, 3:, 3:] = b.velocity_cov
            else:
                H = H_BEACON_POSITION if biased else H_POSITION
                z = np.array([b.position for _, b in sel])
                Rb = np.array([self.config.gnss_split(b)[1] for _, b in sel])
            late0, rej0 = self.bank.late, self.bank.rejected
            _, gated = self.bank.update_gated(rows, tb, z, Rb, H, self._beacon_gate,
                                              check=False)
            self.counters["gated_beacons"] += int(gated.sum())
            self.counters["late_beacons"] += self.bank.late - late0
            self.counters["late_beacons_dropped"] += self.bank.rejected - rej0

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
        combined with :func:`all_of`."""
        if self.observer is None:
            return []
        sd = self.spoof_detector
        return [tr.d_id for tr in self._tracks
                if tr.d_id is not None and (sd is None or not sd.is_flagged(tr.d_id))
                and predicate(tr, self.observer)]


Predicate = Callable[[Track, ObserverState], bool]


def within(distance: float) -> Predicate:
    """Neighbour within ``distance`` [m] of the observer (3-D)."""
    if not distance > 0:
        raise InputError(f"distance: must be > 0, got {distance!r}")
    return lambda tr, o: bool(np.linalg.norm(tr.position - o.position) <= distance)


def behind(half_angle: float = np.pi / 2) -> Predicate:
    """Neighbour behind the observer: the horizontal bearing of the neighbour, measured from the
    observer's backward axis (heading + π), is within ``half_angle`` [rad] (π/2 = the rear half
    plane)."""
    if not 0 < half_angle <= np.pi:
        raise InputError(f"half_angle: must be in (0, π], got {half_angle!r}")

    def pred(tr, o):
        d = tr.position[:2] - o.position[:2]
        n = np.linalg.norm(d)
        if n == 0:
            return False
        back = -np.array([np.cos(o.heading), np.sin(o.heading)])
        return bool(d @ back / n >= np.cos(half_angle) - 1e-12)

    return pred


def approaching() -> Predicate:
    """Neighbour closing in: range rate (p − p_o)·(v − v_o) / |p − p_o| < 0."""
    return lambda tr, o: bool((tr.position - o.position) @ (tr.velocity - o.velocity) < 0)


def all_of(*predicates: Predicate) -> Predicate:
    """Conjunction of predicates."""
    return lambda tr, o: all(p(tr, o) for p in predicates)
