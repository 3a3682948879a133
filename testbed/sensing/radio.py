"""Radio channel: log-distance path loss with log-normal shadowing, sensitivity and RSSI.

Model (Rappaport, *Wireless Communications*, 2nd ed., §4.9–4.10)::

    P_rx(d) = P0 − 10 n log10(max(d, d_min) / d0) + X,     X ~ N(0, σ²)  (dB)
    P0      = P_tx − L0,                                    L0 = 20 log10(4π d0 f / c)

``P0`` is the mean received power at the reference distance ``d0`` = 1 m. ``L0`` is either given
(``reference_loss_db``) or derived from Friis free-space loss at ``carrier_hz``. A packet is
received when its sampled power reaches the receiver sensitivity; the sampled power is the RSSI
reported with it. Shadowing draws are independent per packet (no spatial or temporal
correlation) — the model the paper's large-scale simulation uses (σ = 5/√10 dB, after its
reference EV-Loc).

Ranging inverts the *mean* model: ``d̂ = d0 · 10^((P0 − RSSI) / (10 n))``. Because the shadowing is
Gaussian in dB, the ranging error is multiplicative log-normal, ``ln(d̂/d) ~ N(0, σ_ln)`` with
``σ_ln = σ·ln10 / (10 n)`` (for d ≥ d_min).

Units: distances in m, powers in dBm, gains and losses in dB, frequency in Hz.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from scipy import special

from testbed.errors import ConfigError, TestbedError

SPEED_OF_LIGHT = 299_792_458.0  # m/s, exact (SI definition)


class RadioInputError(TestbedError):
    """A distance or power handed to the channel model is not a finite, valid value."""


def free_space_loss_db(distance_m: float, carrier_hz: float) -> float:
    """Friis free-space path loss 20·log10(4π d f / c) in dB at ``distance_m`` (m), f in Hz."""
    return 20.0 * math.log10(4.0 * math.pi * distance_m * carrier_hz / SPEED_OF_LIGHT)


@dataclasses.dataclass(frozen=True)
class LogDistanceChannel:
    """Log-distance path loss with log-normal shadowing (all fields documented with sources).

    Defaults describe an 802.11a link (the 802.11a timing the network model uses) in
    air-to-air line of sight:

    - ``tx_power_dbm`` = 20 dBm (100 mW): assumption — a typical 5 GHz Wi-Fi radio; below the
      ETSI EN 301 893 limit of 23 dBm EIRP in 5150–5350 MHz.
    - ``carrier_hz`` = 5.18 GHz: 802.11a channel 36 (assumption: any UNII-1 channel).
    - ``reference_loss_db``: ``None`` → Friis free-space loss at d0 = 1 m and ``carrier_hz``
      (46.7 dB at 5.18 GHz), so P0 ≈ −26.7 dBm. Give a number to override (e.g. from a
      calibration fit, :mod:`testbed.sensing.rssi_ranging`).
    - ``exponent`` n = 2.0: free space; published air-to-air LOS measurements report
      n ≈ 2–2.5. Assumption within that range.
    - ``shadowing_sigma_db`` = 5/√10 ≈ 1.58 dB: the paper's RSSI standard deviation (its §V,
      after EV-Loc).
    - ``sensitivity_dbm`` = −82 dBm: IEEE 802.11-2016 Table 17-18, minimum input sensitivity at
      6 Mbit/s (the broadcast/beacon rate). With the defaults the mean link reaches ≈ 580 m.
    - ``noise_floor_dbm`` = −91 dBm: thermal noise kTB over 20 MHz (−101 dBm) plus a 10 dB
      receiver noise figure (the figure 802.11's sensitivity table assumes). Used for SNR.
    - ``min_distance_m`` = 1 m: the log-distance model is a far-field model fitted for d ≥ d0;
      shorter distances are clipped to this value (two airframes of ≈ 0.9–1.2 m span cannot be
      closer anyway).
    """

    tx_power_dbm: float = 20.0
    carrier_hz: float = 5.18e9
    reference_loss_db: float | None = None
    reference_distance_m: float = 1.0
    exponent: float = 2.0
    shadowing_sigma_db: float = 5.0 / math.sqrt(10.0)
    sensitivity_dbm: float = -82.0
    noise_floor_dbm: float = -91.0
    min_distance_m: float = 1.0

    def __post_init__(self) -> None:
        if not self.carrier_hz > 0:
            raise ConfigError(f"radio.carrier_hz must be > 0, got {self.carrier_hz}")
        if not self.reference_distance_m > 0:
            raise ConfigError(
                f"radio.reference_distance_m must be > 0, got {self.reference_distance_m}"
            )
        if not self.exponent > 0:
            raise ConfigError(f"radio.exponent must be > 0, got {self.exponent}")
        if not self.shadowing_sigma_db >= 0:
            raise ConfigError(
                f"radio.shadowing_sigma_db must be >= 0, got {self.shadowing_sigma_db}"
            )
        if not self.min_distance_m > 0:
            raise ConfigError(f"radio.min_distance_m must be > 0, got {self.min_distance_m}")
        if self.reference_loss_db is not None and not math.isfinite(self.reference_loss_db):
            raise ConfigError(
                f"radio.reference_loss_db must be finite, got {self.reference_loss_db}"
            )

    # -- derived constants ---------------------------------------------------------------------
    @functools.cached_property  # a constant of the frozen channel, read per frame and beacon
    def reference_loss(self) -> float:
        """Path loss L0 (dB) at the reference distance d0."""
        if self.reference_loss_db is not None:
            return float(self.reference_loss_db)
        return free_space_loss_db(self.reference_distance_m, self.carrier_hz)

    @functools.cached_property
    def p0_dbm(self) -> float:
        """Mean received power P0 (dBm) at the reference distance d0."""
        return self.tx_power_dbm - self.reference_loss

    @property
    def sigma_ln_range(self) -> float:
        """σ of ln(d̂/d) for RSSI ranging: σ_dB·ln10 / (10 n) (dimensionless)."""
        return self.shadowing_sigma_db * math.log(10.0) / (10.0 * self.exponent)

    @property
    def mean_range_m(self) -> float:
        """Distance (m) where the mean received power equals the sensitivity (50 % reception)."""
        return float(self.range_from_rssi(self.sensitivity_dbm))

    # -- model ---------------------------------------------------------------------------------
    def _distance(self, d: np.ndarray | float) -> np.ndarray:
        d = np.asarray(d, dtype=float)
        # finite and >= 0 in two reductions (NaN fails the first comparison): one check per
        # frame of the swarm network
        if d.size and not (d.min() >= 0 and d.max() < np.inf):
            raise RadioInputError("radio: distances must be finite and >= 0 m")
        return np.maximum(d, self.min_distance_m)

    def mean_rx_power_dbm(self, d: np.ndarray | float) -> np.ndarray:
        """Mean received power (dBm) at distance(s) ``d`` (m, any shape; same shape out).

        Distances below ``min_distance_m`` are clipped to it; negative or non-finite distances
        raise :class:`RadioInputError`.
        """
        d = self._distance(d)
        return self.p0_dbm - 10.0 * self.exponent * np.log10(d / self.reference_distance_m)

    def sample_rx_power_dbm(self, d: np.ndarray | float, rng: np.random.Generator) -> np.ndarray:
        """Received power (dBm) with log-normal shadowing: one independent draw per element of d."""
        mean = self.mean_rx_power_dbm(d)
        return mean + self.shadowing_sigma_db * rng.standard_normal(mean.shape)

    def is_received(self, rx_dbm: np.ndarray | float) -> np.ndarray:
        """Boolean mask (same shape as ``rx_dbm``): the power reaches the receiver sensitivity."""
        return np.asarray(rx_dbm, dtype=float) >= self.sensitivity_dbm

    def reception_probability(self, d: np.ndarray | float) -> np.ndarray:
        """P(packet received) at distance(s) ``d`` (m): Φ((P̄(d) − sensitivity) / σ).

        With σ = 0 this is a step: 1 where the mean power reaches the sensitivity, else 0.
        """
        margin = self.mean_rx_power_dbm(d) - self.sensitivity_dbm
        if self.shadowing_sigma_db == 0:
            return (margin >= 0).astype(float)
        return special.ndtr(margin / self.shadowing_sigma_db)

    def transmit(
        self, d: np.ndarray | float, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Send one packet over each distance in ``d`` (m): returns (received mask, RSSI dBm).

        The RSSI array holds the sampled power for every element; it is meaningful only where
        the mask is true (a receiver reports RSSI only for packets it decodes).
        """
        rssi = self.sample_rx_power_dbm(d, rng)
        return self.is_received(rssi), rssi

    def snr_db(self, rx_dbm: np.ndarray | float) -> np.ndarray:
        """Signal-to-noise ratio (dB) of received power(s) ``rx_dbm`` over the noise floor."""
        return np.asarray(rx_dbm, dtype=float) - self.noise_floor_dbm

    def range_from_rssi(self, rssi_dbm: np.ndarray | float) -> np.ndarray:
        """Invert the mean model: distance (m) at which the mean power equals ``rssi_dbm``.

        ``d0 · 10^((P0 − RSSI) / (10 n))``; not clipped, so an RSSI above P0 gives d < d0.
        Non-finite RSSI raises :class:`RadioInputError`.
        """
        rssi = np.asarray(rssi_dbm, dtype=float)
        if not np.isfinite(rssi).all():
            raise RadioInputError("radio: RSSI values must be finite dBm")
        return self.reference_distance_m * 10.0 ** ((self.p0_dbm - rssi) / (10.0 * self.exponent))
