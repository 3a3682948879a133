"""Parameters of :class:`~pipeline.mapper.DPIMapper` and the GNSS error split they imply."""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import InputError
from .imm import IMMModes
from .robust import check_dof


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

    GNSS error model (:mod:`pipeline.mapper`, "Own position and GNSS bias"): ``gnss_bias_model``
    (default True) estimates a Gauss–Markov bias per mapped D-ID jointly with its track;
    ``gnss_tau`` [s], ``gnss_bias_sigma`` and ``gnss_white_sigma`` (E, N, U) [m] describe a GNSS
    fix whose record does not give its own ``bias_sigma``/``white_sigma``: its ``position_cov``
    is split per axis in the ratio bias² : white². Defaults = the testbed's standalone GNSS
    (``testbed.sensing.gnss.GnssErrorModel``: bias 1.5 m horizontal, 3.0 m vertical per axis,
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

    ``imm``: the tracks' motion model — an interacting multiple model over the
    :class:`~pipeline.imm.IMMModes` (default: cruise 0.5 m/s² and manoeuvre 6 m/s² CV modes,
    :mod:`pipeline.imm`), or None for one CV model of white-acceleration std ``sigma_a``.
    ``vd_error_tau`` [s]: correlation time of the VD points' correlated log-range error
    (``polar.range_bias_sigma``), carried per track as a Gauss–Markov state
    (:class:`~pipeline.kalman.CorrelatedRangeError`) so that 30 Hz frames are not taken as
    independent; None (default): folded into each point's R as white. The camera's log-range
    error on the replay's rendered sequences, each trial's mean removed, has autocorrelation
    0.45 at 0.33 s and 0.12 at 0.67 s for both range estimators (τ ≈ 0.4 s); it is not the
    default because ``range_bias_sigma`` also holds the slow part of the error (a per-trial
    scale), which a 0.4 s state misrepresents (measured on the replay: it moves the box-size
    p90 from 1.13 to 1.36 m and the position NEES only from 52 to 44).
    ``vd_angle_error_tau`` [s]: the correlation time of the VD points' correlated bearing
    errors (``polar.angle_bias_sigma``: a camera's mounting calibration and the box centre's
    offset from the body), carried as two Gauss–Markov states per track (the line of sight's
    cross angles), beside the range error's state or, without ``vd_error_tau``, with the range
    error folded into R; None (default): folded into R as white. ``vd_error_consider`` (with
    ``vd_error_tau``): the range error's state is a Schmidt consider state
    (:class:`~pipeline.kalman.CorrelatedRangeError` ``consider_range``): carried in the
    covariance, never estimated. ``vd_angle_error_covariance_only`` (with
    ``vd_angle_error_tau``): the bearing's two states are carried in the covariance only —
    never estimated and folded into R as white for the gain of the other states
    (``angles_covariance_only``: a consider covariance analysis; P is that estimator's error
    covariance with them). ``vd_error_analysis`` (with ``vd_angle_error_tau``): the filter
    runs as without the bearing's states (their error white in R: its estimates, gains, gates
    and mode probabilities are bit for bit those without the option) and each track carries a
    second covariance with them and with the range's fast part (``polar.range_fast_sigma``,
    which the filter keeps in its white R), the true error covariance of that filter's
    estimate under the fuller error model (:mod:`pipeline.error_analysis`); the tracks'
    records and their NIS report it. A point's declared ``polar.range_bias_tau`` overrides
    ``vd_error_tau`` for its track (``math.inf``: a constant).
    ``beacon_hz`` [Hz]: the beacon rate the range-scale registration counts on to decide whether
    RSSI can inform a VD source's scale (1 Hz, the lowest rate of the testbed's beacons).
    ``camera_outlier_dof``: None (default: Gaussian) or the degrees of freedom ν of a
    Student-t noise for the camera's VD points (``source == "camera"``): each such point is
    fused with its covariance divided by ``min(1, (ν + 3) / (ν + d²))``, d² its NIS against
    the filter's own prediction (:mod:`pipeline.robust`), so a box that holds only part of its
    target pulls the track as far as a plausible point would. Other sources (radar) and the
    beacons stay Gaussian.

    ``bim_position_gate``: None (default: no gate, the paper's BIM) or a probability ``p``: a
    VD/AD pair whose position difference ``Δ`` is implausible, ``|Δ|² / (σ²_vd + σ²_ad) >
    χ²₃⁻¹(p)`` (σ² the per-axis position variances BIM's position feature uses, the AD's with
    its GNSS error, extrapolation and the own fix's), is not offered to BIM (standard
    validation gating before assignment: Bar-Shalom, Willett & Tian, *Tracking and Data
    Fusion*, 2011, §3.2). The similarity alone does not keep such pairs out when the dynamic
    weights give the position feature ~0 weight (the paper's weight rule does so whenever every
    VD P-ID's position differs from all others).

    ``bim_covariance``: how BIM reads a position's (and velocity's) uncertainty — ``"mean"``
    (default: the mean per-axis variance, an isotropic kernel and gate) or ``"full"`` (the
    whole covariance: the ``"mahalanobis"`` kernel of :mod:`pipeline.features` for the default
    position and velocity features, and the gate above as ``Δᵀ(Σ_vd + Σ_ad)⁻¹Δ``). A camera's
    point is sharp across its line of sight and loose along it; ``"full"`` keeps that shape.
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
    imm: IMMModes | None = dataclasses.field(default_factory=IMMModes)
    vd_error_tau: float | None = None
    vd_angle_error_tau: float | None = None
    vd_error_consider: bool = False
    vd_angle_error_covariance_only: bool = False
    vd_error_analysis: bool = False
    beacon_hz: float = 1.0
    bim_covariance: str = "mean"
    camera_outlier_dof: float | None = None

    def __post_init__(self):
        if self.bim_covariance not in ("mean", "full"):
            raise InputError(f"bim_covariance: 'mean' or 'full', not {self.bim_covariance!r}")
        if self.bim_input not in ("track", "measurement"):
            raise InputError(f"bim_input: 'track' or 'measurement', not {self.bim_input!r}")
        g = self.bim_position_gate
        if g is not None and not (isinstance(g, (int, float)) and 0 < g < 1):
            raise InputError(f"bim_position_gate: None or a probability in (0, 1), got {g!r}")
        if self.imm is not None and not isinstance(self.imm, IMMModes):
            raise InputError(f"imm: None or an IMMModes, not {type(self.imm).__name__}")
        if not (isinstance(self.beacon_hz, (int, float)) and np.isfinite(self.beacon_hz)
                and self.beacon_hz > 0):
            raise InputError(f"beacon_hz: must be a finite number > 0 [Hz], got "
                             f"{self.beacon_hz!r}")
        et = self.vd_error_tau
        if et is not None and not (isinstance(et, (int, float)) and np.isfinite(et) and et > 0):
            raise InputError(f"vd_error_tau: None or a finite number > 0 [s], got {et!r}")
        at = self.vd_angle_error_tau
        if at is not None and not (isinstance(at, (int, float)) and np.isfinite(at) and at > 0):
            raise InputError(f"vd_angle_error_tau: None or a finite number > 0 [s], got {at!r}")
        if self.vd_angle_error_covariance_only and at is None:
            raise InputError("vd_angle_error_covariance_only: needs vd_angle_error_tau (the "
                             "bearing's error states); set it false to fold the bearing's "
                             "error into R")
        if self.vd_error_analysis and (at is None or self.vd_angle_error_covariance_only
                                             or self.vd_error_consider):
            raise InputError("vd_error_analysis: needs vd_angle_error_tau (the bearing's "
                             "error process) and neither vd_angle_error_covariance_only nor "
                             "vd_error_consider (the analysed filter estimates its own states); "
                             "set vd_error_analysis=false for those")
        check_dof(self.camera_outlier_dof, "camera_outlier_dof")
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
        return self._bias_fraction * np.diagonal(cov), self._white_by_ratio(cov[None])[0]

    def gnss_white_many(self, records) -> np.ndarray:
        """(k, 3, 3): the white covariance :meth:`gnss_split` gives each of ``records``, those
        split by the config's ratio computed together (the same products, row by row)."""
        if not self.gnss_bias_model:
            return np.array([r.position_cov for r in records], float).reshape(-1, 3, 3)
        out = np.empty((len(records), 3, 3))
        ratio = [q for q, r in enumerate(records) if r.bias_sigma is None]
        for q, r in enumerate(records):
            if r.bias_sigma is not None:
                out[q] = np.diag(r.white_sigma**2)
        if ratio:
            out[ratio] = self._white_by_ratio(np.array([records[q].position_cov for q in ratio]))
        return out

    def _white_by_ratio(self, cov: np.ndarray) -> np.ndarray:
        """The white part D cov D of fixes' covariances ``cov`` (k, 3, 3) split by the config's
        bias² : white² ratio, D = diag(√(1 − f))."""
        d = np.sqrt(1.0 - self._bias_fraction)
        return d[None, :, None] * cov * d[None, None, :]


#: MapperConfig fields settable as ``KEY=VALUE`` text (scalars; the IMM modes and the GNSS
#: tuples are set from Python)
_TEXT_FIELDS = {f.name: f for f in dataclasses.fields(MapperConfig)
                if f.name not in ("imm", "gnss_bias_sigma", "gnss_white_sigma")}


def mapper_config_from_text(items, base: MapperConfig | None = None) -> MapperConfig:
    """A :class:`MapperConfig` with ``KEY=VALUE`` overrides (e.g. ``vd_angle_error_tau=10``,
    ``vd_error_consider=true``, ``range_scale_tau=none``): a value is ``none``, ``true`` /
    ``false`` for a bool field, a number, or text for a text field. A bad key or value raises
    :class:`InputError` naming it; the config's own checks follow. The overrides apply to
    ``base`` (default: :class:`MapperConfig`'s defaults)."""
    kw = {}
    for item in items:
        key, sep, text = str(item).partition("=")
        key, text = key.strip(), text.strip()
        if not sep or key not in _TEXT_FIELDS:
            raise InputError(f"mapper option {item!r}: KEY=VALUE with KEY one of "
                             f"{', '.join(sorted(_TEXT_FIELDS))}")
        default = _TEXT_FIELDS[key].default
        low = text.lower()
        if low == "none":
            kw[key] = None
        elif isinstance(default, bool):
            if low not in ("true", "false"):
                raise InputError(f"mapper option {key}: true or false, got {text!r}")
            kw[key] = low == "true"
        elif isinstance(default, str):
            kw[key] = text
        else:
            try:
                kw[key] = float(text)
            except ValueError:
                raise InputError(f"mapper option {key}: a number or none, got {text!r}") from None
    return MapperConfig(**kw) if base is None else dataclasses.replace(base, **kw)


def mapper_overrides(config: MapperConfig, base: MapperConfig | None = None) -> dict:
    """The text-settable fields of ``config`` that differ from ``base`` (default: the
    defaults)."""
    base = base or MapperConfig()
    return {k: getattr(config, k) for k in _TEXT_FIELDS
            if getattr(config, k) != getattr(base, k)}
