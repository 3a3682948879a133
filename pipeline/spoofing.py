r"""Spoofing detection: AD P-IDs that what the observer sees does not confirm.

"Communicate with what you see": a beacon is trusted only while the observer's VD can vouch for
it. :class:`SpoofDetector` is an optional component of :class:`~pipeline.mapper.DPIMapper`
(``DPIMapper(spoof_detector=SpoofDetector(visibility))``). A flagged D-ID never enters the
D-ID ⇄ P-ID table, is taken off any track holding it, its beacons are not fused, and
:meth:`~pipeline.mapper.DPIMapper.select` never returns it (no EC unicast reaches it).
Three rules, each with a threshold derived from a false-alarm budget (:class:`SpoofConfig`):

**Unconfirmed** (ghost). The latest beacon of a D-ID is extrapolated to ``t`` (claim
``p + v τ``, covariance ``C + τ² C_v + (½ a_max τ²)² I``); the visibility model gives the
probability ``Pd`` that the VD detects a vehicle there (0 outside every sensor's FOV shrunk by
a 3σ margin, or behind a nearer track). The claim is *confirmed* when a VD point lies inside
its χ²₃ gate ``confirm_probability``. An honest vehicle misses a run of expected epochs with
probability ``Π (1 − Pd_k)``; the D-ID is flagged when that product is ``≤ α`` and the run
holds at least ``n_min = ⌈min_unconfirmed_time / epoch_period⌉`` epochs (``Pd = 0`` epochs
are neutral). Such a run starts at most once per epoch, so ``α = false_alarm_per_s ·
epoch_period`` bounds the honest false alarms per vehicle-second in view.

**Liar** (position-shifting). For a D-ID with a VD point this epoch (its track's, or, when it
is not mapped, the confirming point of smallest NIS) the residual ``claim − VD point`` and
``S = C_claim + R_vd`` are kept for ``liar_window`` seconds; the D-ID is flagged when the mean
residual's Mahalanobis distance exceeds the χ²₃ quantile ``liar_probability``. An honest
residual is GNSS error plus VD noise, so its statistic is at most χ²₃. Limit: the GNSS bias
is persistent (Gauss–Markov), so a constant offset of a few σ cannot be told from an honest
bias of that size (detection ``ncx2.sf(χ²₃(p), 3, k²)`` at ``k σ``). A mapped pair whose
single-epoch residual fails the confirmation gate is *vetoed* (:attr:`SpoofDetector.vetoed`):
the mapper takes the D-ID off the track and the unconfirmed rule handles it.

**Jump** (D-ID thief, restamped replay). Consecutive beacons ``a``, ``b`` of one D-ID must be
kinematically consistent. With both velocities, ``Δ = p_b − p_a − ½ (v_a + v_b) Δt`` with
covariance ``G + ¼ Δt² (C_va + C_vb) + (¼ a_jump Δt²)² I`` (the trapezoid rule is off by at
most ``a_jump Δt² / 4`` for ``|accel| ≤ a_jump``); otherwise ``Δ = p_b − p_a − v_a Δt`` with
``G + Δt² C_v + (½ a_jump Δt²)² I``. ``G = C_a + C_b``, or, when both beacons carry the GNSS
bias/white split, only what does not cancel between two fixes of one receiver:
``W_a + W_b + 2 σ_b² (1 − e^{−Δt/τ})`` with ``τ = jump_bias_tau``. Flagged when
``Δᵀ S⁻¹ Δ`` exceeds the χ²₃ quantile ``jump_probability``: two senders of one D-ID at
different places alternate and jump at every switch.

**Clearing**. A flag clears when none of its rules has fired for ``clear_after`` seconds
(``jump_clear_after`` for the jump rule; doubled per earlier flag of the D-ID, at most
``clear_after_max``), each has since seen ``clear_confirmations`` pieces of consistent
evidence, and the last liar tests fell inside the stricter ``clear_probability`` gate
(hysteresis). An honest vehicle once wrong recovers; a ghost never seen stays flagged. State
of a D-ID the mapper forgets is dropped.

Frames: world ENU [m, m/s], angles [rad]. Sensor angles are relative to the observer's heading
(azimuth, counter-clockwise) and the local level (elevation).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from scipy.stats import chi2

from .errors import InputError
from .pids import ADPID, ObserverState

RULES = ("unconfirmed", "liar", "jump")

#: beyond this gap [s] between two fixes of a D-ID the jump rule does not apply: its
#: acceleration bound ½·a·Δt² has long outgrown any jump (and would overflow past ~1e76 s)
JUMP_HORIZON_S = 1e6


@dataclasses.dataclass(frozen=True)
class SensorFOV:
    """One VD sensor's coverage: range ``[min_range, max_range]`` [m], azimuth sector centred on
    ``azimuth_center`` [rad, from the heading, CCW] with half width ``azimuth_half_width`` [rad]
    (π = all round), elevation ``[elevation_min, elevation_max]`` [rad], detection probability
    ``p_detect`` per epoch of a vehicle inside it."""

    name: str
    max_range: float
    min_range: float = 0.0
    azimuth_center: float = 0.0
    azimuth_half_width: float = math.pi
    elevation_min: float = -math.pi / 2
    elevation_max: float = math.pi / 2
    p_detect: float = 0.95

    def __post_init__(self):
        v = [self.max_range, self.min_range, self.azimuth_center, self.azimuth_half_width,
             self.elevation_min, self.elevation_max, self.p_detect]
        if not all(math.isfinite(x) for x in v):
            raise InputError(f"sensor {self.name!r}: parameters must be finite, got {v}")
        if not 0 <= self.min_range < self.max_range:
            raise InputError(f"sensor {self.name!r}: need 0 <= min_range < max_range")
        if not 0 < self.azimuth_half_width <= math.pi:
            raise InputError(f"sensor {self.name!r}: azimuth_half_width must be in (0, π]")
        if not -math.pi / 2 <= self.elevation_min < self.elevation_max <= math.pi / 2:
            raise InputError(f"sensor {self.name!r}: elevation limits must be increasing "
                             "within [-π/2, π/2]")
        if not 0 <= self.p_detect < 1:
            raise InputError(f"sensor {self.name!r}: p_detect must be in [0, 1)")


@dataclasses.dataclass(frozen=True)
class VisibilityModel:
    """Where the observer's VD should see a vehicle: the union of ``sensors`` minus occlusion.

    ``body_radius`` [m]: a nearer track hides a claim whose bearing lies within its angular
    radius ``asin(body_radius / r_track)`` (0.6 m: the ZF-F1200's half wheelbase, the larger of
    the paper's airframes — an assumption for every airframe). ``margin_sigma``: a claim counts
    as inside a sensor's range/FOV only ``margin_sigma`` claim standard deviations inside its
    edges (so an honest vehicle just outside is not expected). Tracks within that margin of the
    claim are taken to be the claimed vehicle itself, not an occluder.
    """

    sensors: tuple[SensorFOV, ...]
    body_radius: float = 0.6
    margin_sigma: float = 3.0

    def __post_init__(self):
        if not self.sensors:
            raise InputError("visibility: at least one sensor needed")
        if not (self.body_radius >= 0 and self.margin_sigma >= 0):
            raise InputError("visibility: body_radius and margin_sigma must be >= 0")

    def __call__(self, observer: ObserverState, claims: np.ndarray, sigma: np.ndarray,
                 occluders: np.ndarray) -> np.ndarray:
        """Detection probability (n,) of claims (n, 3) world [m] with position std ``sigma``
        (n,) [m], given the tracks ``occluders`` (m, 3) world [m]."""
        rel = claims - observer.position
        r = np.linalg.norm(rel, axis=1)
        rs = np.maximum(r, 1e-9)
        az = np.arctan2(rel[:, 1], rel[:, 0]) - observer.heading
        el = np.arcsin(np.clip(rel[:, 2] / rs, -1, 1))
        m = self.margin_sigma * sigma
        ang_m = np.arctan2(m, rs)
        miss = np.ones(len(claims))
        for s in self.sensors:
            daz = np.abs((az - s.azimuth_center + np.pi) % (2 * np.pi) - np.pi)
            inside = (r >= s.min_range + m) & (r <= s.max_range - m) \
                & (el >= s.elevation_min + ang_m) & (el <= s.elevation_max - ang_m)
            if s.azimuth_half_width < math.pi:
                inside &= daz <= s.azimuth_half_width - ang_m
            miss = np.where(inside, miss * (1 - s.p_detect), miss)
        pd = 1 - miss
        if len(occluders) and len(claims):
            orel = occluders - observer.position
            ro = np.maximum(np.linalg.norm(orel, axis=1), 1e-9)
            cosang = (rel @ orel.T) / (rs[:, None] * ro[None, :])
            ang = np.arccos(np.clip(cosang, -1, 1))
            radius = np.arcsin(np.clip(self.body_radius / ro, 0, 1))
            itself = np.linalg.norm(claims[:, None] - occluders[None], axis=2) <= m[:, None]
            nearer = ro[None, :] < (r - m)[:, None]
            hidden = ((ang < radius[None, :]) & nearer & ~itself).any(axis=1)
            pd = np.where(hidden, 0.0, pd)
        return pd


Visibility = Callable[[ObserverState, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclasses.dataclass(frozen=True)
class SpoofConfig:
    """Thresholds of :class:`SpoofDetector` (the module docstring derives them).

    ``false_alarm_per_s``: design budget of the unconfirmed rule per honest vehicle-second in
    view (1e-4, ten times below the required 1e-3 /s; the rest is margin for the gate's own
    misses and manoeuvres). ``epoch_period`` [s]: VD epoch (0.1 s, the synthetic swarm's 10 Hz).
    ``min_unconfirmed_time`` [s]: shortest unconfirmed run that flags (0.5 s).
    ``confirm_probability``: χ²₃ gate of a VD confirmation (0.9999, the mapper's beacon gate).
    ``a_max`` [m/s²]: acceleration margin of a claim's extrapolation (5 m/s², an assumption
    above the synthetic swarm's 3 m/s²).
    ``liar_window`` [s], ``liar_min_samples``, ``liar_probability`` (0.999: ≤ 0.1 % of the time
    per honest vehicle). ``jump_probability`` (1 − 1e-7) and ``jump_a_max`` [m/s²] (10 m/s²: an
    aggressive multirotor manoeuvre, an assumption). ``clear_after`` [s] (3 s) and
    ``jump_bias_tau`` [s] (30 s: the shortest GNSS bias correlation time assumed; the
    synthetic swarm's is 100 s, the testbed's standalone preset 300 s).
    ``jump_clear_after`` [s] (30 s, an assumption): the wait of a jump flag — an honest
    vehicle trips the jump gate once in 10⁷ beacons, so a slow recovery costs it nothing,
    while a thief that comes within the gate of its victim (its switches then look honest)
    is not trusted again after a few seconds. ``pd_adapt_tau`` [s] (5 s) and
    ``pd_adapt_min`` (20 expected epochs): the model's Pd is scaled down by the detection rate
    measured on trusted D-IDs (a degraded VD — fog, a detector missing 20 % — must not turn
    honest misses into ghosts); 0 disables.
    ``clear_confirmations`` (10 VD epochs = 1 s at 10 Hz; ``clear_beacons`` = 3 for the jump
    rule) — assumptions; ``clear_probability`` (0.9): hysteresis of the liar test — a flag
    clears only after ``clear_confirmations`` consecutive mean residuals inside this stricter
    χ²₃ quantile (6.25 against the firing gate 16.27), applied to the mean of the window's
    single-epoch NIS (robust to residuals of opposite sign that cancel in the mean residual
    when an unmapped claim is confirmed by different VD points); each new flag of the same D-ID
    doubles the wait, up to ``clear_after_max`` (60 s), so an attacker that stops lying
    briefly is not trusted at once.
    """

    false_alarm_per_s: float = 1e-4
    epoch_period: float = 0.1
    min_unconfirmed_time: float = 0.5
    confirm_probability: float = 0.9999
    a_max: float = 5.0
    liar_window: float = 3.0
    liar_min_samples: int = 10
    liar_probability: float = 0.999
    jump_probability: float = 1 - 1e-7
    jump_a_max: float = 10.0
    clear_after: float = 3.0
    clear_after_max: float = 60.0
    jump_clear_after: float = 30.0
    jump_bias_tau: float = 30.0
    clear_probability: float = 0.9
    pd_adapt_tau: float = 5.0
    pd_adapt_min: float = 20.0
    clear_confirmations: int = 10
    clear_beacons: int = 3

    def __post_init__(self):
        for name in ("false_alarm_per_s", "epoch_period", "min_unconfirmed_time", "a_max",
                     "liar_window", "jump_a_max", "clear_after", "clear_after_max",
                     "jump_clear_after", "jump_bias_tau"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0) or (v == 0 and name in (
                    "false_alarm_per_s", "epoch_period")):
                raise InputError(f"spoof config: {name} must be finite and > 0, got {v!r}")
        for name in ("confirm_probability", "liar_probability", "jump_probability",
                     "clear_probability"):
            v = getattr(self, name)
            if not 0 < v < 1:
                raise InputError(f"spoof config: {name} must be in (0, 1), got {v!r}")
        if self.false_alarm_per_s * self.epoch_period >= 1:
            raise InputError("spoof config: false_alarm_per_s · epoch_period must be < 1")

    @property
    def alpha(self) -> float:
        """Miss-run probability that flags: ``false_alarm_per_s · epoch_period``."""
        return self.false_alarm_per_s * self.epoch_period

    @property
    def n_min(self) -> int:
        """Shortest unconfirmed run [epochs]: ⌈min_unconfirmed_time / epoch_period⌉."""
        return max(1, math.ceil(self.min_unconfirmed_time / self.epoch_period - 1e-9))

    def misses_needed(self, p_detect: float) -> int:
        """Epochs of misses that flag a vehicle seen with ``p_detect`` each epoch:
        max(n_min, ⌈ln α / ln(1 − Pd)⌉)."""
        return max(self.n_min, math.ceil(math.log(self.alpha) / math.log(1 - p_detect) - 1e-9))


@dataclasses.dataclass
class _State:
    """Evidence on one D-ID."""

    run_log_miss: float = 0.0
    run_len: int = 0
    residuals: deque = dataclasses.field(default_factory=deque)  # (t, r, S, NIS)
    sums: tuple = (np.zeros(3), np.zeros((3, 3)), 0.0)  # running sums of r, S, NIS
    appends: int = 0
    last: ADPID | None = None
    times_flagged: int = 0
    liar_ok: int = 0  # consecutive liar tests below the clearing gate
    fired: dict = dataclasses.field(default_factory=dict)  # rule -> last time it fired
    evidence: dict = dataclasses.field(default_factory=dict)  # rule -> consistent since fired


@dataclasses.dataclass(frozen=True)
class Flag:
    """A flagged D-ID: the ``rule`` that raised it first and when (``t`` [s])."""

    d_id: str
    rule: str
    t: float


class SpoofDetector:
    """Flags D-IDs whose beacons the observer's VD does not confirm (module docstring).

    ``visibility``: a :class:`VisibilityModel` or any callable with its signature.
    ``config``: :class:`SpoofConfig`. After each mapper step :attr:`flagged` holds the flagged
    D-IDs, :attr:`flags` their :class:`Flag` records, :attr:`history` every flag raised and
    cleared (``(t, d_id, rule, "raised"|"cleared")``), :attr:`counters` the rule firings.
    :attr:`vetoed`: D-IDs whose mapping this epoch failed the confirmation gate against their
    own track's VD point — a wrong mapping, not evidence against the sender (an honest vehicle
    out of view can be matched to a visible track when its partner's beacon is missing); the
    mapper takes them off their tracks for this epoch without flagging them.
    """

    def __init__(self, visibility: Visibility, config: SpoofConfig | None = None):
        if not callable(visibility):
            raise InputError("visibility: a VisibilityModel or a callable")
        self.visibility = visibility
        self.config = config or SpoofConfig()
        c = self.config
        self._confirm_gate = float(chi2.ppf(c.confirm_probability, 3))
        self._liar_gate = float(chi2.ppf(c.liar_probability, 3))
        self._jump_gate = float(chi2.ppf(c.jump_probability, 3))
        self._clear_gate = float(chi2.ppf(c.clear_probability, 3))
        self._log_alpha = math.log(c.alpha)
        self._state: dict[str, _State] = {}
        self.flags: dict[str, Flag] = {}
        self.history: list[tuple[float, str, str, str]] = []
        self.counters = {r: 0 for r in RULES}
        self.vetoed: set[str] = set()
        self.pd_scale = 1.0
        self._pd_t: float | None = None
        self._pd_counts = np.zeros(3)  # EWMA: expected epochs, Σ model Pd, Σ detected
        self._prev_mapped: set[str] = set()

    @property
    def flagged(self) -> frozenset[str]:
        return frozenset(self.flags)

    def is_flagged(self, d_id: str) -> bool:
        return d_id in self.flags

    # -- evidence ---------------------------------------------------------------------------
    def _fire(self, d_id: str, rule: str, t: float) -> None:
        st = self._state[d_id]
        st.fired[rule] = t
        st.evidence[rule] = 0
        self.counters[rule] += 1
        if d_id not in self.flags:
            st.times_flagged += 1
            self.flags[d_id] = Flag(d_id, rule, t)
            self.history.append((t, d_id, rule, "raised"))

    def _consistent(self, d_id: str, rule: str) -> None:
        st = self._state[d_id]
        if rule in st.fired:
            st.evidence[rule] += 1

    def on_beacons(self, t: float, beacons: Sequence[ADPID]) -> None:
        """Jump rule over this step's received beacons (the mapper hands them all, stale ones
        included): each against the newest beacon of its D-ID held (forwards or backwards)."""
        c = self.config
        for b in sorted(beacons, key=lambda b: b.t):
            st = self._state.setdefault(b.d_id, _State())
            a = st.last
            if a is None:
                st.last = b
                continue
            if b.t > a.t:
                st.last = b
            elif b.t == a.t and np.array_equal(b.position, a.position):
                continue  # a duplicate
            # an older (stale) beacon is tested backwards from the newest: a second sender
            # whose fixes always arrive just before the owner's would otherwise stay hidden
            dt = abs(b.t - a.t)
            if dt > JUMP_HORIZON_S:  # fixes from different flights: no jump to test
                continue
            S = self._jump_noise(a, b, dt)
            if a.velocity is not None and b.velocity is not None:
                # trapezoid: both ends' velocities; |accel| ≤ a_jump bounds its error by
                # a_jump Δt² / 4 (module docstring)
                pred = a.position + 0.5 * (b.t - a.t) * (a.velocity + b.velocity)
                S = S + (0.25 * c.jump_a_max * dt**2) ** 2 * np.eye(3) + \
                    0.25 * dt**2 * (a.velocity_cov + b.velocity_cov)
            else:
                pred = a.position + ((b.t - a.t) * a.velocity if a.velocity is not None
                                     else 0.0)
                S = S + (0.5 * c.jump_a_max * dt**2) ** 2 * np.eye(3)
                if a.velocity is not None:
                    S = S + dt**2 * a.velocity_cov
            d = b.position - pred
            nis = float(d @ np.linalg.solve(S, d))
            if nis > self._jump_gate:
                self._fire(b.d_id, "jump", t)
            elif nis <= self._clear_gate:
                self._consistent(b.d_id, "jump")
            elif "jump" in st.fired:  # between the gates: no evidence either way, restart
                st.evidence["jump"] = 0

    def _jump_noise(self, a: ADPID, b: ADPID, dt: float) -> np.ndarray:
        """Covariance of the GNSS part of ``p_b − p_a`` [m²]: with both fixes' bias/white
        split the bias cancels but for its drift, ``W_a + W_b + 2 σ_b² (1 − exp(−Δt/τ))``
        (τ = ``jump_bias_tau``); without it the full covariances ``C_a + C_b``."""
        wa, wb = getattr(a, "white_sigma", None), getattr(b, "white_sigma", None)
        ba, bb = getattr(a, "bias_sigma", None), getattr(b, "bias_sigma", None)
        if wa is None or wb is None or ba is None or bb is None:
            return a.position_cov + b.position_cov
        drift = 2 * np.maximum(ba, bb) ** 2 * (1 - math.exp(-dt / self.config.jump_bias_tau))
        return np.diag(np.square(wa) + np.square(wb) + drift)

    def _claims(self, t: float, ad: Mapping[str, ADPID], max_age: float):
        c = self.config
        ids, pos, cov = [], [], []
        for d, b in ad.items():
            tau = t - b.t
            if tau > max_age:
                continue
            p, C = b.position, b.position_cov.copy()
            if b.velocity is not None:
                p = p + tau * b.velocity
                C = C + tau**2 * b.velocity_cov
            C = C + (0.5 * c.a_max * tau**2) ** 2 * np.eye(3)
            ids.append(d)
            pos.append(p)
            cov.append(C)
        if not ids:
            return ids, np.zeros((0, 3)), np.zeros((0, 3, 3))
        return ids, np.array(pos), np.array(cov)

    def on_epoch(self, t: float, observer: ObserverState, ad: Mapping[str, ADPID],
                 max_age: float, vd_points: np.ndarray, vd_cov: np.ndarray,
                 mapped: Mapping[str, int], tracks: np.ndarray) -> None:
        """Unconfirmed and liar rules at time ``t`` [s].

        ``ad``: the mapper's AD table (latest beacon per D-ID; entries older than ``max_age``
        [s] are not claims). ``vd_points`` (M, 3) world [m] with ``vd_cov`` (M, 3, 3) [m²]: this
        epoch's VD P-IDs. ``mapped``: D-ID → index of the VD point of the track holding it.
        ``tracks`` (n, 3) world [m]: track positions (occluders).
        """
        c = self.config
        self.vetoed = set()
        for d in [d for d in self._state if d not in ad]:  # the mapper forgot it
            del self._state[d]
            if self.flags.pop(d, None) is not None:
                self.history.append((t, d, "forgotten", "cleared"))
        ids, claims, ccov = self._claims(t, ad, max_age)
        if ids:
            sigma = np.sqrt(np.trace(ccov, axis1=1, axis2=2) / 3)
            pd = np.asarray(self.visibility(observer, claims, sigma, tracks), float)
            if pd.shape != (len(ids),):
                raise InputError(f"visibility: returned shape {pd.shape}, expected "
                                 f"({len(ids)},)")
            pd = self._adapt_pd(t, ids, pd, mapped)
            confirmed = np.zeros(len(ids), bool)
            best = np.full(len(ids), -1)
            if len(vd_points):
                diff = claims[:, None, :] - vd_points[None, :, :]
                S = ccov[:, None] + vd_cov[None, :]
                nis = np.einsum("nmi,nmi->nm", diff, np.linalg.solve(S, diff[..., None])[..., 0])
                confirmed = (nis <= self._confirm_gate).any(axis=1)
                best = np.where(confirmed, np.argmin(nis, axis=1), -1)
            for k, d in enumerate(ids):
                st = self._state.setdefault(d, _State())
                if confirmed[k]:
                    st.run_log_miss, st.run_len = 0.0, 0
                    self._consistent(d, "unconfirmed")
                elif pd[k] > 0:
                    st.run_log_miss += math.log1p(-min(float(pd[k]), 1 - 1e-12))
                    st.run_len += 1
                    if st.run_len >= c.n_min and st.run_log_miss <= self._log_alpha:
                        self._fire(d, "unconfirmed", t)
            pairs = []
            for k, d in enumerate(ids):
                i = mapped.get(d)
                if i is None:  # not mapped (or flagged): the VD point that confirms it
                    i = int(best[k])
                if i >= 0:
                    pairs.append((k, i))
            if pairs:
                kk, ii = np.array(pairs).T
                r, S = claims[kk] - vd_points[ii], ccov[kk] + vd_cov[ii]
                nis1 = np.einsum("ni,ni->n", r, np.linalg.solve(S, r[..., None])[..., 0])
                tested = []
                for n, k in enumerate(kk):
                    if nis1[n] > self._confirm_gate:
                        self.vetoed.add(ids[k])  # the mapping, not the sender, is wrong
                    elif self._liar_push(ids[k], t, r[n], S[n], float(nis1[n])):
                        tested.append(ids[k])
                if tested:
                    self._liar_test(t, tested)
        self._clear(t)

    def _adapt_pd(self, t, ids, pd, mapped) -> np.ndarray:
        """Scale the model's Pd by the detection rate measured on trusted D-IDs (mapped now or
        last epoch, not flagged, expected visible): EWMA counts with time constant
        ``pd_adapt_tau``; the scale min(1, measured / model) is used once ``pd_adapt_min``
        expected epochs are held."""
        c = self.config
        if c.pd_adapt_tau <= 0:
            return pd
        dt = 0.0 if self._pd_t is None else max(t - self._pd_t, 0.0)
        self._pd_t = t
        self._pd_counts *= math.exp(-dt / c.pd_adapt_tau)
        for k, d in enumerate(ids):
            if pd[k] > 0 and d not in self.flags and (d in mapped or d in self._prev_mapped):
                self._pd_counts += (1.0, pd[k], float(d in mapped))
        self._prev_mapped = set(mapped)
        n, model, seen = self._pd_counts
        if n < c.pd_adapt_min or model <= 0:
            return pd
        self.pd_scale = min(1.0, seen / model)
        return pd * self.pd_scale

    def _liar_push(self, d: str, t: float, r: np.ndarray, S: np.ndarray, nis1: float) -> bool:
        """Add (t, r, S, single-epoch NIS) to the D-ID's window (running sums); True once the
        window holds ``liar_min_samples``."""
        c = self.config
        st = self._state[d]
        q = st.residuals
        q.append((t, r, S, nis1))
        st.sums = (st.sums[0] + r, st.sums[1] + S, st.sums[2] + nis1)
        while q and q[0][0] < t - c.liar_window:
            _, r0, S0, n0 = q.popleft()
            st.sums = (st.sums[0] - r0, st.sums[1] - S0, st.sums[2] - n0)
        st.appends += 1
        if st.appends % 64 == 0:  # re-sum now and then: no drift from add/subtract
            st.sums = (np.sum([x[1] for x in q], axis=0), np.sum([x[2] for x in q], axis=0),
                       float(sum(x[3] for x in q)))
        return len(q) >= c.liar_min_samples

    def _liar_test(self, t: float, ids: list[str]) -> None:
        """The two window statistics of each D-ID (one batched solve) and their decisions."""
        sts = [self._state[d] for d in ids]
        n = np.array([len(st.residuals) for st in sts], float)
        rbar = np.array([st.sums[0] for st in sts]) / n[:, None]
        Sbar = np.array([st.sums[1] for st in sts]) / n[:, None, None]
        nis = np.einsum("ni,ni->n", rbar, np.linalg.solve(Sbar, rbar[..., None])[..., 0])
        mean_nis = np.array([st.sums[2] for st in sts]) / n
        for d, st, x, mx in zip(ids, sts, nis, mean_nis, strict=True):
            ok = mx <= self._clear_gate
            st.liar_ok = st.liar_ok + 1 if ok else 0
            if x > self._liar_gate:
                self._fire(d, "liar", t)
            elif ok:
                self._consistent(d, "liar")

    def _clear(self, t: float) -> None:
        c = self.config
        need = {"unconfirmed": c.clear_confirmations, "liar": c.clear_confirmations,
                "jump": c.clear_beacons}
        for d in list(self.flags):
            st = self._state[d]
            scale = 2.0 ** (st.times_flagged - 1)
            wait = {r: min((c.jump_clear_after if r == "jump" else c.clear_after) * scale,
                           c.clear_after_max) for r in st.fired}
            if st.liar_ok >= c.clear_confirmations and all(
                    t - tf >= wait[r] and st.evidence[r] >= need[r]
                    for r, tf in st.fired.items()):
                del self.flags[d]
                st.fired.clear()
                st.evidence.clear()
                self.history.append((t, d, "all", "cleared"))


def synthetic_visibility(config, vd_range: float | None = None) -> VisibilityModel:
    """The visibility of :mod:`testbed.experiments.synthetic_swarm`'s observer: 360° coverage (its
    assumption of
    several cameras) with detection probability ``config.p_detect`` out to ``vd_range`` [m]
    (default: the diagonal of the box, i.e. everywhere)."""
    reach = float(np.linalg.norm(config.box)) if vd_range is None else float(vd_range)
    return VisibilityModel((SensorFOV("synthetic-360", reach, p_detect=config.p_detect),))
