r"""Range-scale registration of a biased VD range sensor against the beacons' RSSI ranges.

A camera's range from the box size is off by a factor that changes slowly: the shape factor of one
attitude and view of the target (``detectors.vd_features``: −30 %…+40 % between extreme views)
and the focal-length calibration error. Its error is a log scale ``k`` (``r̂ = e^k·r·e^w``, ``w``
white) that a filter fed with VD alone cannot see, and treating it as white noise makes the
fused track inherit it. Once DPI-Mapping has matched a VD P-ID to a D-ID, that neighbour's beacons
bring an independent range, RSSI ranging (``ADPID.rssi_range``, a log-normal error of σ_ln
= σ_dB·ln10/(10 n), unbiased in log once the path-loss model is calibrated). Their log ratio
measures ``k``:

    m = ln r̂_vd − ln r̂_rssi = k + w_vd − w_rssi,   var m = σ_w,vd² + σ_ln,rssi²

(the VD range of the D-ID's track in the same step as the beacon: in the replay the beacon is
≤ 33 ms older than the frame, at ≤ 1 m/s range rate a ≤ 3 cm difference, neglected).

One scalar Kalman filter per VD ``source`` (``"camera"``): ``k`` is a first-order Gauss–Markov
process with time constant ``tau`` and stationary variance σ_k² (the P-IDs'
``range_bias_sigma²``), ``k ← a·k``, ``P ← a²P + (1 − a²)σ_k²``, ``a = e^{−Δt/τ}``. Every VD
P-ID of that source is then corrected before association: ``r ← r·e^{−k̂}`` with
``σ_r² = r²(σ_w,vd² + P)`` (the scale's remaining uncertainty folded in as white, as the whole
correlated part is without registration), so the first step before any beacon is exactly the
unregistered one (k̂ = 0, P = σ_k²).

Registration only where it helps: a comparison has variance σ_m² = σ_w,vd² + σ_ln,rssi², and
about ``beacon_hz·τ`` of them fall within one time constant, so over τ they carry the information
``beacon_hz·τ/σ_m²`` about ``k`` against the prior's ``1/σ_k²``. A source whose prior is tighter
than that (``σ_k² · beacon_hz · τ < σ_m²``: a VD range already better than what RSSI can tell
it) is not registered: its comparisons are counted in ``skipped`` and it keeps its own scale.

This is a *decoupled* (two-stage) bias estimate (Friedland, IEEE TAC 1969): ``k`` learns only
from VD-versus-RSSI comparisons, not from the tracker's innovations. Estimated jointly in the
track filter instead, ``e^k·r`` is pinned by 30 Hz VD while every range innovation (a
manoeuvre the CV model lags, for instance) is split between range and scale, so the joint
estimate of ``k`` drifts between beacons. Approximations: one
scale per source, common to all targets (exact for the calibration part and for one neighbour,
as in the replay; in a swarm it tracks the mean bias over the mapped neighbours), and the
registration's error is not correlated with the track's.
"""

from __future__ import annotations

import dataclasses
import math

from ._checks import check_positive
from .pids import VDPID, PolarMeasurement


@dataclasses.dataclass
class _Scale:
    k: float
    P: float
    t: float


class RangeScaleRegistration:
    """Per-source log range scale ``k`` (module docstring); ``tau`` [s] its time constant."""

    def __init__(self, tau: float = 10.0, beacon_hz: float = 1.0):
        self.tau = check_positive("tau", tau)
        self.beacon_hz = check_positive("beacon_hz", beacon_hz)
        self._s: dict[str, _Scale] = {}
        self.updates = 0  # beacon comparisons fused
        self.skipped = 0  # comparisons of sources the RSSI cannot inform (module docstring)

    def informative(self, prior_var: float, comparison_var: float) -> bool:
        """Whether comparisons of variance ``comparison_var`` at ``beacon_hz`` tell more
        about ``k`` over one time constant than its prior of variance ``prior_var`` does."""
        return prior_var * self.beacon_hz * self.tau >= comparison_var

    def scale(self, source: str) -> tuple[float, float]:
        """``(k̂, P)`` of ``source`` at its last time; ``(0, nan)`` if never seen."""
        s = self._s.get(source)
        return (0.0, math.nan) if s is None else (s.k, s.P)

    def _predicted(self, source: str, t: float, var: float) -> _Scale:
        """The scale of ``source`` predicted to ``t`` with stationary variance ``var`` (a new
        record; the filter is unchanged)."""
        s = self._s.get(source)
        if s is None:
            return _Scale(0.0, var, t)
        if not t > s.t:
            return _Scale(s.k, s.P, s.t)
        a = math.exp(-(t - s.t) / self.tau)
        return _Scale(a * s.k, a * a * s.P + (1.0 - a * a) * var, t)

    def correct(self, pids: list[VDPID], t: float) -> list[VDPID]:
        """``pids`` with every polar measurement that declares a ``range_bias_sigma`` corrected
        by its source's scale predicted to ``t`` [s] (module docstring); the others as they
        are. A corrected one's ``range_bias_sigma`` is the scale's remaining std √P (its σ_r
        stays the white part). Does not change the filter."""
        out = []
        for p in pids:
            pm = p.polar
            if pm is None or pm.range_bias_sigma is None:
                out.append(p)
                continue
            s = self._predicted(p.source, t, pm.range_bias_sigma**2)
            r = pm.r * math.exp(-s.k)
            white = pm.sigma_r / pm.r if pm.r > 0 else 0.0
            out.append(dataclasses.replace(p, polar=dataclasses.replace(
                pm, r=r, sigma_r=r * white, range_bias_sigma=math.sqrt(s.P))))
        return out

    def update(self, raw: PolarMeasurement, source: str, t: float, rssi_range: float,
               rssi_sigma_ln: float) -> bool:
        """Fuse one comparison of the uncorrected VD measurement ``raw`` (with its
        ``range_bias_sigma``) against an RSSI range [m] of log std ``rssi_sigma_ln``, at ``t``
        [s]. Returns False (nothing fused) when either range is not positive or the comparison
        cannot inform the scale (module docstring)."""
        if raw.range_bias_sigma is None or not (raw.r > 0 and rssi_range > 0) or \
                not rssi_sigma_ln > 0:
            return False
        white = raw.sigma_r / raw.r
        if not self.informative(raw.range_bias_sigma**2, white * white + rssi_sigma_ln**2):
            self.skipped += 1
            return False
        s = self._s[source] = self._predicted(source, t, raw.range_bias_sigma**2)
        m = math.log(raw.r / rssi_range)
        K = s.P / (s.P + white * white + rssi_sigma_ln * rssi_sigma_ln)
        s.k += K * (m - s.k)
        s.P *= 1.0 - K
        self.updates += 1
        return True
