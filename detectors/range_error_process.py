r"""How a camera's range error evolves over time, measured on rendered sequences.

A range estimator's log error ``x_t = ln(r̂_t / r_t)`` along a flight is modelled as a slow
first-order Gauss–Markov part, a fast one and a white part, each zero-mean over the flights:

    C(ℓ) = E[x_t x_{t+ℓ}] = s·e^{−|ℓ|/τ_s} + f·e^{−|ℓ|/τ_f} + w·[ℓ = 0]

``C`` is pooled over the flights *without* removing each flight's mean: an error that stays the
same all flight (a shape factor of one view, a calibration offset, or a bias the estimator
shares over the flights) is the slow part a filter cannot average away, and a filter that only
knows a zero-mean error has to carry it as such. The fit is least squares on ``C(ℓ)``, ℓ ≥ 1
frame (the white part is ``C(0)`` minus the rest), out to ``max_lag`` (default: half the
shortest flight); two parts with time constants within a factor :data:`MERGE_RATIO` are merged.

What the filter is told (:class:`detectors.vd_features.RangeModel`): the *correlated fraction*
``ρ = s / C(0)`` (the share of σ_ln² that a track carries as a Gauss–Markov state) and its
correlation time ``τ_s`` — None when the fitted τ_s exceeds the flights' length, which the data
cannot resolve (the filter keeps its own assumption then). The fast part, a few frames long,
stays in the filter's white share; the model also declares its share and time constant
(``fast_fraction``, ``fast_time``), so that an error analysis beside the filter can count
the frames it spans as the dependent draws they are.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy.optimize import curve_fit

from detectors.errors import DatasetError

#: Two fitted parts whose time constants are within this factor are one process (an
#: autocovariance of a few seconds cannot separate them; the fit then splits one arbitrarily).
MERGE_RATIO = 2.0


@dataclasses.dataclass(frozen=True)
class RangeErrorProcess:
    """A fitted log-range error process (module docstring): variances ``slow``, ``fast``,
    ``white`` (of ln r̂/r), time constants ``slow_tau``, ``fast_tau`` [s], the shortest
    flight ``span_s`` [s] and the number of error samples ``samples``."""

    slow: float
    slow_tau: float
    fast: float
    fast_tau: float
    white: float
    span_s: float
    samples: int

    @property
    def total(self) -> float:
        return self.slow + self.fast + self.white

    @property
    def correlated_fraction(self) -> float:
        """ρ: the slow part's share of the variance."""
        return self.slow / self.total if self.total > 0 else 0.0

    @property
    def correlation_time(self) -> float | None:
        """τ_s [s], or None when it exceeds the shortest flight (not resolved)."""
        return None if self.slow_tau > self.span_s else self.slow_tau

    @property
    def fast_fraction(self) -> float:
        """The fast part's share of the variance (a filter folds it into its white R)."""
        return self.fast / self.total if self.total > 0 else 0.0

    def autocovariance(self, lag_s: np.ndarray) -> np.ndarray:
        """The model's C at lags ``lag_s`` [s] (white only at 0)."""
        lag = np.abs(np.asarray(lag_s, float))
        return (self.slow * np.exp(-lag / self.slow_tau) + self.fast * np.exp(-lag / self.fast_tau)
                + self.white * (lag == 0))


def empirical_autocovariance(series: Sequence[np.ndarray], max_lag: int) -> np.ndarray:
    """(max_lag + 1,) ``C(ℓ)`` pooled over ``series`` (one array per flight, one sample per
    frame, NaN where the estimator gave nothing): the mean of ``x_t x_{t+ℓ}`` over every pair
    with both samples present, flights not de-meaned."""
    C = np.empty(max_lag + 1)
    for k in range(max_lag + 1):
        prod = np.concatenate([x[:len(x) - k] * x[k:] for x in series if len(x) > k])
        ok = np.isfinite(prod)
        C[k] = prod[ok].mean() if ok.any() else np.nan
    return C


def fit_error_process(series: Sequence[np.ndarray], dt: float,
                      max_lag: int | None = None) -> RangeErrorProcess:
    """Fit the module's model to flights ``series`` (log errors per frame, NaN for none) sampled
    every ``dt`` [s]. Raises :class:`DatasetError` for fewer than two flights, flights shorter
    than 10 frames or too few samples."""
    series = [np.asarray(x, float) for x in series]
    if len(series) < 2:
        raise DatasetError(f"range error process: need >= 2 flights, got {len(series)}")
    shortest = min(len(x) for x in series)
    if shortest < 10:
        raise DatasetError(f"range error process: a flight has {shortest} frames (< 10)")
    n = int(sum(np.isfinite(x).sum() for x in series))
    if n < 50:
        raise DatasetError(f"range error process: {n} error samples (< 50)")
    if not dt > 0:
        raise DatasetError(f"range error process: dt must be > 0 s, got {dt!r}")
    L = max_lag if max_lag is not None else max(3, shortest // 2)
    C = empirical_autocovariance(series, L)
    lag = np.arange(L + 1) * dt
    ok = np.isfinite(C)
    ok[0] = False

    def model(x, s, ts, f, tf):
        return s * np.exp(-x / ts) + f * np.exp(-x / tf)

    c1 = float(C[1])
    span = (shortest - 1) * dt
    p0 = (max(0.8 * c1, 1e-12), max(span, 2 * dt), max(0.2 * c1, 1e-12), 3 * dt)
    hi_var = max(2.0 * float(np.nanmax(np.abs(C))), 1e-9)
    (s, ts, f, tf), _ = curve_fit(model, lag[ok], C[ok], p0=p0,
                                  bounds=([0, dt, 0, dt / 4], [hi_var, 1e4, hi_var, span]),
                                  maxfev=20000)
    if tf > ts:  # name the parts by their time constants
        s, ts, f, tf = f, tf, s, ts
    if ts < MERGE_RATIO * tf:  # one process split in two: not separable, merge them
        ts = (s * ts + f * tf) / (s + f) if s + f > 0 else ts
        s, f = s + f, 0.0
    white = max(float(C[0]) - s - f, 0.0)
    return RangeErrorProcess(float(s), float(ts), float(f), float(tf), white, float(span), n)
