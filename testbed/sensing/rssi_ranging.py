"""RSSI ranging (the paper's AD-only method): calibrate the log-distance model, then invert it.

Calibration (the paper's Fig. 5a, simulated): an anchor vehicle hovers, a second one steps away
from it through a set of known distances and broadcasts beacons at every step; the anchor records
the RSSI of every beacon it receives. Only the true distance matters, so the flight is geometric
(no physics). A least-squares fit of::

    RSSI = P0 − 10 n log10(d / d0) + ε,      ε ~ N(0, σ²)

gives P0 (dBm), n and their standard errors (ordinary least squares, s²(XᵀX)⁻¹ with
s² = RSS / (N − 2)). Ranging inverts the fit, ``d̂ = d0·10^((P0 − RSSI)/(10 n))``; its error is
multiplicative log-normal with σ_ln = σ·ln10/(10 n).

Lost packets give no RSSI; near the sensitivity edge the surviving RSSIs are biased high
(censoring), so keep the calibration distances where reception is near-certain (the fit reports
how many packets were lost).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from testbed.errors import ConfigError
from testbed.sensing.radio import LogDistanceChannel, RadioInputError


@dataclasses.dataclass(frozen=True)
class CalibrationPlan:
    """The simulated calibration flight. Assumptions (the paper gives no numbers): 20
    log-spaced stops from 2 m to 100 m, 20 beacons received per stop, both vehicles at 15 m
    (the M300's height in the paper's experiment), the mover stepping east of the anchor."""

    min_distance_m: float = 2.0
    max_distance_m: float = 100.0
    steps: int = 20
    beacons_per_step: int = 20
    height_m: float = 15.0

    def __post_init__(self) -> None:
        if not 0 < self.min_distance_m < self.max_distance_m:
            raise ConfigError(
                "calibration needs 0 < min_distance_m < max_distance_m, got "
                f"{self.min_distance_m}, {self.max_distance_m}"
            )
        if self.steps < 2:
            raise ConfigError(f"calibration.steps must be >= 2, got {self.steps}")
        if self.beacons_per_step < 1:
            raise ConfigError(
                f"calibration.beacons_per_step must be >= 1, got {self.beacons_per_step}"
            )

    def distances(self) -> np.ndarray:
        """(steps,) stop distances in m, log-spaced."""
        return np.geomspace(self.min_distance_m, self.max_distance_m, self.steps)


@dataclasses.dataclass(frozen=True)
class CalibrationData:
    """RSSI samples of a calibration flight: ``distance_m`` (N,) true anchor–mover distances
    (m) of the received beacons, ``rssi_dbm`` (N,) their RSSI, ``lost`` packets not received."""

    distance_m: np.ndarray
    rssi_dbm: np.ndarray
    lost: int


def simulate_calibration(
    channel: LogDistanceChannel, plan: CalibrationPlan, rng: np.random.Generator
) -> CalibrationData:
    """Fly ``plan`` over ``channel``: positions of anchor and mover at each stop, the true
    distance between them, one channel draw per beacon; keep the received ones."""
    anchor = np.array([0.0, 0.0, plan.height_m])
    stops = anchor + np.outer(plan.distances(), [1.0, 0.0, 0.0])  # mover positions (steps, 3)
    d = np.repeat(np.linalg.norm(stops - anchor, axis=1), plan.beacons_per_step)
    ok, rssi = channel.transmit(d, rng)
    return CalibrationData(distance_m=d[ok], rssi_dbm=rssi[ok], lost=int((~ok).sum()))


@dataclasses.dataclass(frozen=True)
class RssiFit:
    """Fitted log-distance model. Powers in dBm, ``sigma_db`` the residual σ (dB);
    ``covariance`` (2, 2) of (P0, n)."""

    p0_dbm: float
    exponent: float
    p0_se_db: float
    exponent_se: float
    covariance: np.ndarray
    sigma_db: float
    n_samples: int
    reference_distance_m: float = 1.0

    @property
    def sigma_ln(self) -> float:
        """σ of ln(d̂/d): σ·ln10/(10 n)."""
        return self.sigma_db * math.log(10.0) / (10.0 * self.exponent)

    def range_m(self, rssi_dbm: np.ndarray | float) -> np.ndarray:
        """Distance estimate(s) (m) for RSSI value(s) (dBm), any shape."""
        rssi = np.asarray(rssi_dbm, dtype=float)
        if not np.all(np.isfinite(rssi)):
            raise RadioInputError("rssi ranging: RSSI values must be finite dBm")
        return self.reference_distance_m * 10.0 ** ((self.p0_dbm - rssi) / (10.0 * self.exponent))

    def log_range_se(self, rssi_dbm: np.ndarray | float) -> np.ndarray:
        """Standard error of ln d̂ due to the fit's parameter uncertainty (delta method), same
        shape as ``rssi_dbm``. Add σ_ln² for the total error of one measurement."""
        rssi = np.asarray(rssi_dbm, dtype=float)
        k = math.log(10.0) / (10.0 * self.exponent)
        g0 = np.full_like(rssi, k)  # ∂ ln d̂ / ∂P0
        g1 = -k * (self.p0_dbm - rssi) / self.exponent  # ∂ ln d̂ / ∂n
        c = self.covariance
        return np.sqrt(g0**2 * c[0, 0] + 2 * g0 * g1 * c[0, 1] + g1**2 * c[1, 1])

    def to_dict(self) -> dict[str, float | int]:
        return {
            "p0_dbm": self.p0_dbm, "exponent": self.exponent, "p0_se_db": self.p0_se_db,
            "exponent_se": self.exponent_se, "p0_exponent_cov": float(self.covariance[0, 1]),
            "sigma_db": self.sigma_db, "sigma_ln": self.sigma_ln, "n_samples": self.n_samples,
            "reference_distance_m": self.reference_distance_m,
        }


def fit_log_distance(
    distance_m: np.ndarray, rssi_dbm: np.ndarray, reference_distance_m: float = 1.0
) -> RssiFit:
    """Least-squares fit of P0 and n to samples (N,) of distance (m) and RSSI (dBm), N ≥ 3 with
    at least two distinct distances."""
    d = np.asarray(distance_m, dtype=float).ravel()
    y = np.asarray(rssi_dbm, dtype=float).ravel()
    if d.shape != y.shape:
        raise ConfigError(f"rssi fit: {d.size} distances but {y.size} RSSI values")
    if d.size < 3 or np.unique(d).size < 2:
        raise ConfigError("rssi fit: need at least 3 samples at 2 or more distinct distances")
    if not (np.all(np.isfinite(d)) and np.all(d > 0) and np.all(np.isfinite(y))):
        raise ConfigError("rssi fit: distances must be finite and > 0, RSSI finite")
    x = np.column_stack([np.ones_like(d), -10.0 * np.log10(d / reference_distance_m)])
    beta, *_ = np.linalg.lstsq(x, y, rcond=None)
    resid = y - x @ beta
    s2 = float(resid @ resid) / (d.size - 2)
    cov = s2 * np.linalg.inv(x.T @ x)
    return RssiFit(
        p0_dbm=float(beta[0]), exponent=float(beta[1]), p0_se_db=math.sqrt(cov[0, 0]),
        exponent_se=math.sqrt(cov[1, 1]), covariance=cov, sigma_db=math.sqrt(s2),
        n_samples=int(d.size), reference_distance_m=reference_distance_m,
    )


def calibrate(channel: LogDistanceChannel, plan: CalibrationPlan, seed: int):
    """The calibration flight of ``plan`` over ``channel`` (shadowing seeded by ``seed``) and
    its least-squares fit: ``(data, fit)``."""
    data = simulate_calibration(channel, plan, np.random.default_rng(seed))
    return data, fit_log_distance(data.distance_m, data.rssi_dbm, channel.reference_distance_m)


def plot_calibration(path, data, fit, channel) -> None:
    """RSSI against log distance: the beacons, the fit with a ±σ band and the true mean (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from testbed.io import atomic

    d = np.geomspace(data.distance_m.min(), data.distance_m.max(), 200)
    k = -10.0 * np.log10(d / fit.reference_distance_m)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    ax.scatter(data.distance_m, data.rssi_dbm, s=6, alpha=0.4, label="received beacons")
    ax.plot(d, fit.p0_dbm + fit.exponent * k, "C3",
            label=f"fit: P0={fit.p0_dbm:.1f} dBm, n={fit.exponent:.2f}")
    ax.fill_between(d, fit.p0_dbm + fit.exponent * k - fit.sigma_db,
                    fit.p0_dbm + fit.exponent * k + fit.sigma_db, color="C3", alpha=0.15,
                    label=f"±σ = {fit.sigma_db:.2f} dB")
    ax.plot(d, channel.mean_rx_power_dbm(d), "k--", lw=1, label="true mean")
    ax.set_xscale("log")
    ax.set_xlabel("distance (m)")
    ax.set_ylabel("RSSI (dBm)")
    ax.set_title("Simulated RSSI calibration flight")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    atomic.write_figure(fig, path, format="png")
