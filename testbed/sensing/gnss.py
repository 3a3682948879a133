"""GNSS receiver error model: a slowly varying first-order Gauss–Markov bias plus white noise.

Per axis (ENU; the two horizontal axes share one σ, the vertical has its own)::

    b_{k+1} = e^{−Δt/T} b_k + σ_b √(1 − e^{−2Δt/T}) w_k,      w_k ~ N(0, 1)
    p̂_k     = p_k + b_k + σ_w v_k,                             v_k ~ N(0, 1)
    v̂_k     = v_k + σ_v u_k,                                   u_k ~ N(0, 1)

The bias update is the exact discretisation of the Ornstein–Uhlenbeck process with stationary
standard deviation σ_b and correlation time T, so it holds for any (irregular) Δt ≥ 0: the
autocorrelation of the bias at lag τ is exp(−τ/T). The first fix draws the bias from the
stationary distribution N(0, σ_b²). Velocity errors are white (Doppler-derived velocity has no
slowly varying part worth modelling at these time scales; assumption).

Two presets (:data:`STANDALONE`, :data:`RTK`) carry documented defaults; TOML tables in
``configs/sensors.toml`` override them field by field.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from testbed.errors import ConfigError, TestbedError
from testbed.sim.state import VehicleState


class GnssInputError(TestbedError):
    """A GNSS fix was requested at a time earlier than the previous one, or with bad values."""


@dataclasses.dataclass(frozen=True)
class GnssErrorModel:
    """Error figures of one GNSS receiver mode. Distances in m, speeds in m/s, times in s.

    Defaults are the standalone (SPS, no RTK) figures — see :data:`STANDALONE` for sources.
    """

    horizontal_bias_sigma_m: float = 1.5
    vertical_bias_sigma_m: float = 3.0
    bias_time_constant_s: float = 300.0
    horizontal_white_sigma_m: float = 0.3
    vertical_white_sigma_m: float = 0.5
    horizontal_velocity_sigma_m_s: float = 0.1
    vertical_velocity_sigma_m_s: float = 0.15

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"gnss.{f.name} must be finite and >= 0, got {v}")
        if not self.bias_time_constant_s > 0:
            raise ConfigError(
                f"gnss.bias_time_constant_s must be > 0, got {self.bias_time_constant_s}"
            )

    @property
    def bias_sigma(self) -> np.ndarray:
        """(3,) stationary bias σ per ENU axis (m)."""
        h, v = self.horizontal_bias_sigma_m, self.vertical_bias_sigma_m
        return np.array([h, h, v])

    @property
    def white_sigma(self) -> np.ndarray:
        """(3,) white position noise σ per ENU axis (m)."""
        h, v = self.horizontal_white_sigma_m, self.vertical_white_sigma_m
        return np.array([h, h, v])

    @property
    def velocity_sigma(self) -> np.ndarray:
        """(3,) velocity noise σ per ENU axis (m/s)."""
        h, v = self.horizontal_velocity_sigma_m_s, self.vertical_velocity_sigma_m_s
        return np.array([h, h, v])


#: Standalone GNSS (SPS, single frequency). Sources: the paper says GNSS error "may achieve
#: several meters"; DJI M300 hover accuracy with GPS only is ±1.5 m horizontal, ±0.5 m vertical
#: (DJI M300 RTK specs). Per-axis bias σ 1.5 m horizontal gives a 2-D RMS of ≈ 2.2 m and a 95 %
#: radius of ≈ 3.7 m ("several metres"); vertical bias σ 3 m (vertical GNSS error is typically
#: about twice the horizontal; GPS SPS Performance Standard 2020 quotes ≤ 8 m horizontal and
#: ≤ 15 m vertical at 95 % as global averages). The white part (0.3/0.5 m) and T = 300 s
#: (ionospheric/multipath errors decorrelate over minutes) are assumptions. Velocity σ 0.1 m/s
#: horizontal: assumption, twice the 0.05 m/s a u-blox M8 datasheet quotes.
STANDALONE = GnssErrorModel()

@dataclasses.dataclass(frozen=True)
class RtkErrorModel(GnssErrorModel):
    """RTK fixed solution (its own defaults, so a TOML table overrides them field by field).

    Source: DJI M300 RTK specs, RTK positioning accuracy (fixed) 1 cm + 1 ppm horizontal,
    1.5 cm + 1 ppm vertical. Split into a slowly varying part and a white part of the same order
    (assumption); velocity σ 0.03/0.05 m/s is an assumption.
    """

    horizontal_bias_sigma_m: float = 0.007
    vertical_bias_sigma_m: float = 0.01
    bias_time_constant_s: float = 300.0
    horizontal_white_sigma_m: float = 0.007
    vertical_white_sigma_m: float = 0.011
    horizontal_velocity_sigma_m_s: float = 0.03
    vertical_velocity_sigma_m_s: float = 0.05


#: RTK preset (see :class:`RtkErrorModel`).
RTK = RtkErrorModel()


class GaussMarkovProcess:
    """First-order Gauss–Markov (Ornstein–Uhlenbeck) process of any shape, exact for any Δt.

    ``sigma`` (broadcastable to ``shape``) is the stationary standard deviation, ``tau_s`` the
    correlation time (s). The initial value is drawn from the stationary distribution.
    """

    def __init__(
        self, sigma: np.ndarray | float, tau_s: float, rng: np.random.Generator,
        shape: tuple[int, ...] = (3,),
    ):
        if not tau_s > 0:
            raise ConfigError(f"Gauss–Markov tau_s must be > 0, got {tau_s}")
        self.sigma = np.broadcast_to(np.asarray(sigma, dtype=float), shape).copy()
        self.tau_s = float(tau_s)
        self.rng = rng
        self.value = self.sigma * rng.standard_normal(shape)

    def step(self, dt: float) -> np.ndarray:
        """Advance by ``dt`` ≥ 0 seconds and return the new value (same shape)."""
        if not (math.isfinite(dt) and dt >= 0):
            raise GnssInputError(f"Gauss–Markov step: dt must be finite and >= 0, got {dt}")
        phi = math.exp(-dt / self.tau_s)
        q = math.sqrt(max(0.0, -math.expm1(-2.0 * dt / self.tau_s)))  # √(1 − e^{−2Δt/T})
        self.value = phi * self.value + q * self.sigma * self.rng.standard_normal(self.value.shape)
        return self.value


@dataclasses.dataclass(frozen=True)
class GnssFix:
    """One GNSS fix of vehicle ``name`` at time ``t`` (s): measured ENU position (3,) m and
    velocity (3,) m/s; ``bias`` (3,) m is the slowly varying error at ``t`` (evaluation only)."""

    name: str
    t: float
    position: np.ndarray
    velocity: np.ndarray
    bias: np.ndarray


class GnssReceiver:
    """A vehicle's GNSS receiver: call :meth:`measure` with non-decreasing times."""

    def __init__(self, model: GnssErrorModel, rng: np.random.Generator):
        self.model = model
        self.rng = rng
        self._bias = GaussMarkovProcess(model.bias_sigma, model.bias_time_constant_s, rng)
        self._t: float | None = None

    def measure(self, state: VehicleState) -> GnssFix:
        """Fix for the true ``state``; ``state.t`` must not precede the previous fix.

        ``state.t`` (s) must be finite and ``state.position`` / ``state.velocity`` finite (3,)
        ENU arrays (m, m/s); otherwise :class:`GnssInputError` is raised before any state
        changes (a NaN truth would otherwise pass straight into the fix).
        """
        t = float(state.t)
        if not math.isfinite(t):
            raise GnssInputError(f"gnss {state.name}: fix time t must be finite, got {state.t}")
        truth = {}
        for label in ("position", "velocity"):
            value = np.asarray(getattr(state, label), dtype=float)
            if value.shape != (3,) or not np.isfinite(value).all():
                raise GnssInputError(f"gnss {state.name}: true {label} must be 3 finite ENU "
                                     f"values, got {getattr(state, label)!r}")
            truth[label] = value
        if self._t is not None:
            if t < self._t:
                raise GnssInputError(
                    f"gnss {state.name}: fix at t={t} s precedes the previous one at {self._t} s"
                )
            self._bias.step(t - self._t)
        self._t = t
        m = self.model
        bias = self._bias.value.copy()
        pos = truth["position"] + bias + m.white_sigma * self.rng.standard_normal(3)
        vel = truth["velocity"] + m.velocity_sigma * self.rng.standard_normal(3)
        return GnssFix(name=state.name, t=t, position=pos, velocity=vel, bias=bias)
