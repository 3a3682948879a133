"""Bianchi's saturation-throughput model of the 802.11 DCF (basic access), to validate the MAC.

G. Bianchi, "Performance analysis of the IEEE 802.11 distributed coordination function", IEEE
JSAC 18(3), 2000. n saturated stations, all in range, ideal channel, no capture. Each station
transmits in a slot with probability τ; a transmission collides with probability
p = 1 − (1 − τ)^(n−1). τ as a function of p comes from the backoff chain; we use its renewal
form (Kumar, Altman, Miorandi & Goyal, "New insights from a fixed-point analysis of single cell
IEEE 802.11 WLANs", IEEE/ACM ToN 15(3), 2007), which also covers a finite retry limit:

    τ(p) = Σ_{k=0}^{K} p^k  /  Σ_{k=0}^{K} p^k (W_k + 1)/2,     W_k = min(2^k W, 2^m W)

where W = CWmin + 1, 2^m W = CWmax + 1 and K + 1 the number of transmissions allowed (K = ∞ gives
Bianchi's eq. (7)). The fixed point is solved by bracketing on p. Throughput (eq. (13)):

    S = P_s P_tr E[P] / ((1 − P_tr) σ + P_tr P_s T_s + P_tr (1 − P_s) T_c)

with P_tr = 1 − (1 − τ)^n, P_s = n τ (1 − τ)^(n−1) / P_tr, σ the slot, and for 802.11a basic
access T_s = T_DATA + SIFS + T_ACK + DIFS and T_c = T_DATA + EIFS (stations that saw a corrupted
frame wait EIFS, IEEE 802.11-2016 §10.3.2.3.7; Bianchi's original T_c ends with DIFS because his
model predates that detail).
"""

from __future__ import annotations

import dataclasses
import math

from scipy import optimize

from testbed.swarm.errors import NetworkError
from testbed.swarm.timing import SECOND, Dot11aTiming, ack_rate


def _stage_windows(cw_min: int, cw_max: int, stages: int) -> list[int]:
    w, out = cw_min + 1, []
    for _ in range(stages):
        out.append(min(w, cw_max + 1))
        w *= 2
    return out


def tau_of_p(p: float, cw_min: int, cw_max: int, retry_limit: int | None) -> float:
    """Per-slot transmission probability τ given the collision probability ``p`` (renewal form).

    ``retry_limit``: transmissions allowed per frame (None: unlimited, Bianchi's assumption).
    """
    if retry_limit is None:
        return bianchi_closed_form_tau(p, cw_min, cw_max)
    windows = _stage_windows(cw_min, cw_max, retry_limit)
    num = sum(p**k for k in range(retry_limit))
    den = sum(p**k * (windows[k] + 1) / 2 for k in range(retry_limit))
    return num / den


def bianchi_closed_form_tau(p: float, cw_min: int, cw_max: int) -> float:
    """Bianchi's eq. (7) for τ(p) with unlimited retries (an independent check of the sum form)."""
    w = cw_min + 1
    m = round(math.log2((cw_max + 1) / w))
    if abs(1 - 2 * p) < 1e-12:
        p = 0.5 - 1e-9  # removable singularity at p = 1/2
    return 2 * (1 - 2 * p) / ((1 - 2 * p) * (w + 1) + p * w * (1 - (2 * p) ** m))


def fixed_point(n: int, cw_min: int, cw_max: int, retry_limit: int | None) -> tuple[float, float]:
    """Solve τ = τ(p), p = 1 − (1 − τ)^(n−1) for ``n`` ≥ 1 stations; returns (τ, p)."""
    if n < 1:
        raise NetworkError(f"bianchi: number of stations must be >= 1, got {n}")
    if n == 1:
        return tau_of_p(0.0, cw_min, cw_max, retry_limit), 0.0

    def g(p: float) -> float:
        return p - (1 - (1 - tau_of_p(p, cw_min, cw_max, retry_limit)) ** (n - 1))

    p = optimize.brentq(g, 0.0, 1 - 1e-12, xtol=1e-15)
    return tau_of_p(p, cw_min, cw_max, retry_limit), p


@dataclasses.dataclass(frozen=True)
class BianchiResult:
    """Model outputs: τ, p, P_tr, P_s, T_s and T_c (s), throughput (bit/s of MSDU payload)."""

    n: int
    tau: float
    p: float
    p_tr: float
    p_s: float
    ts_s: float
    tc_s: float
    throughput_bps: float


def saturation_throughput(n: int, msdu_bytes: int, rate_mbps: int,
                          timing: Dot11aTiming | None = None,
                          retry_limit: int | None = -1) -> BianchiResult:
    """Bianchi saturation throughput of ``n`` stations sending ``msdu_bytes`` at ``rate_mbps``.

    ``retry_limit`` = −1 (default) takes ``timing.short_retry_limit``; None means unlimited.
    """
    t = timing or Dot11aTiming()
    limit = t.short_retry_limit if retry_limit == -1 else retry_limit
    tau, p = fixed_point(n, t.cw_min, t.cw_max, limit)
    t_data = t.data_airtime_ns(msdu_bytes, rate_mbps)
    t_ack = t.ack_airtime_ns(ack_rate(rate_mbps))
    ts = (t_data + t.sifs_ns + t_ack + t.difs_ns) / SECOND
    tc = (t_data + t.eifs_ns) / SECOND
    sigma = t.slot_ns / SECOND
    p_tr = 1 - (1 - tau) ** n
    p_s = n * tau * (1 - tau) ** (n - 1) / p_tr
    s = p_s * p_tr * 8 * msdu_bytes / ((1 - p_tr) * sigma + p_tr * p_s * ts
                                       + p_tr * (1 - p_s) * tc)
    return BianchiResult(n=n, tau=tau, p=p, p_tr=p_tr, p_s=p_s, ts_s=ts, tc_s=tc,
                         throughput_bps=s)
