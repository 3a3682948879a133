"""GNSS error model: Gauss–Markov bias autocorrelation, irregular steps, white noise, RTK level."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from testbed.errors import ConfigError
from testbed.sensing.gnss import (
    RTK,
    STANDALONE,
    GaussMarkovProcess,
    GnssErrorModel,
    GnssInputError,
    GnssReceiver,
)
from testbed.sim.state import VehicleState

Z999 = stats.norm.ppf(0.9995)  # two-sided 99.9 %


def _state(t: float, pos=(0.0, 0.0, 10.0), vel=(1.0, 2.0, 0.5)) -> VehicleState:
    return VehicleState("uav", t, np.array(pos, float), np.array(vel, float),
                        np.array([0, 0, 0, 1.0]), np.zeros(3))


def _sample_acf(x: np.ndarray, k: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-k], x[k:]) / np.dot(x, x))


def test_bias_autocorrelation_matches_exp_minus_tau_over_t():
    tau_c, dt, n = 300.0, 15.0, 20_000  # dt = T/20
    gm = GaussMarkovProcess(np.array([1.5, 1.5, 3.0]), tau_c, np.random.default_rng(7))
    series = np.array([gm.step(dt).copy() for _ in range(n)])
    phi = math.exp(-dt / tau_c)
    for k in (5, 20, 40):
        rho = math.exp(-k * dt / tau_c)
        # Bartlett's formula for the sample autocorrelation of an AR(1) with coefficient φ:
        # var ρ̂_k ≈ [(1+φ²)(1−φ^{2k})/(1−φ²) − 2kφ^{2k}] / n
        var = ((1 + phi**2) * (1 - phi ** (2 * k)) / (1 - phi**2) - 2 * k * phi ** (2 * k)) / n
        for axis in range(3):
            est = _sample_acf(series[:, axis], k)
            assert abs(est - rho) < Z999 * math.sqrt(var), (k, axis, est, rho)


def test_irregular_steps_give_the_same_correlation_and_stay_stationary():
    # M independent processes stepped by random, irregular dts that add up to τ = T: the
    # ensemble correlation of b(0) and b(τ) must be e^{−1}; its standard error (Fisher) is
    # ≈ (1 − ρ²)/√M. The stationary variance must stay σ² (s.e. σ²·√(2/M)).
    m, tau_c, sigma = 4000, 100.0, 2.0
    rng = np.random.default_rng(11)
    gm = GaussMarkovProcess(sigma, tau_c, rng, shape=(m,))
    b0 = gm.value.copy()
    for dt in rng.dirichlet(np.ones(37)) * tau_c:
        gm.step(float(dt))
    rho = math.exp(-1.0)
    assert abs(np.corrcoef(b0, gm.value)[0, 1] - rho) < Z999 * (1 - rho**2) / math.sqrt(m)
    assert abs(gm.value.var() - sigma**2) < Z999 * sigma**2 * math.sqrt(2 / m)
    before = gm.value.copy()
    np.testing.assert_array_equal(gm.step(0.0), before)  # Δt = 0 changes nothing


def test_receiver_white_noise_and_velocity_sigma():
    model = GnssErrorModel(bias_time_constant_s=1e9)  # bias frozen: errors minus bias are white
    rx = GnssReceiver(model, np.random.default_rng(3))
    n = 10_000
    fixes = [rx.measure(_state(0.1 * i)) for i in range(n)]
    pos_err = np.array([f.position - f.bias for f in fixes]) - [0, 0, 10]
    vel_err = np.array([f.velocity for f in fixes]) - [1, 2, 0.5]
    for err, sig in ((pos_err, model.white_sigma), (vel_err, model.velocity_sigma)):
        assert np.all(np.abs(err.mean(0)) < Z999 * sig / math.sqrt(n))
        assert np.all(np.abs(err.std(0, ddof=1) - sig) < Z999 * sig / math.sqrt(2 * (n - 1)))


@pytest.mark.parametrize("model", [RTK, STANDALONE], ids=["rtk", "sps"])
def test_95_percent_horizontal_radius_matches_the_rayleigh_quantile(model):
    """Each receiver's first fix has a fresh stationary bias (the bias is correlated in time, so
    one receiver's successive fixes are not independent samples; n independent receivers are).
    Its horizontal error is then a circular 2-D Gaussian with per-axis σ = √(σ_b² + σ_w²), whose
    radius is Rayleigh: the 95 % radius is σ √(−2 ln 0.05) = 2.448 σ (RTK 2.4 cm, SPS 3.7 m:
    "several metres"). The sample 95th percentile of n draws has s.e. √(p(1−p)/n) / f(r₉₅) with
    the Rayleigh pdf f(r) = r/σ² e^{−r²/2σ²} = 0.05 · r₉₅/σ² at r₉₅, i.e. 1.1 % of r₉₅ for
    n = 4000; the tolerance is 3.3 s.e. (two-sided 99.9 %)."""
    rng = np.random.default_rng(5)
    n, p = 4000, 0.95
    e = [np.linalg.norm(GnssReceiver(model, rng).measure(_state(0.0)).position[:2])
         for _ in range(n)]
    sigma = math.hypot(model.horizontal_bias_sigma_m, model.horizontal_white_sigma_m)
    r95 = sigma * math.sqrt(-2.0 * math.log(1.0 - p))
    pdf = r95 / sigma**2 * math.exp(-(r95**2) / (2.0 * sigma**2))
    se = math.sqrt(p * (1.0 - p) / n) / pdf
    assert abs(np.percentile(e, 95) - r95) < Z999 * se


def test_bad_inputs_raise_typed_errors():
    rx = GnssReceiver(STANDALONE, np.random.default_rng(0))
    rx.measure(_state(1.0))
    with pytest.raises(GnssInputError, match="precedes"):
        rx.measure(_state(0.5))
    draws_before = rx.rng.bit_generator.state
    for bad in (_state(2.0, pos=(0.0, float("nan"), 10.0)), _state(2.0, vel=(0.0, math.inf, 0.0)),
                _state(float("nan")), _state(2.0, pos=(0.0, 10.0))):
        with pytest.raises(GnssInputError, match="finite"):
            rx.measure(bad)
    assert rx.rng.bit_generator.state == draws_before  # refused before any draw or bias step
    assert rx.measure(_state(2.0)).t == 2.0
    with pytest.raises(ConfigError, match="bias_time_constant_s"):
        GnssErrorModel(bias_time_constant_s=0.0)
    with pytest.raises(ConfigError, match="horizontal_white_sigma_m"):
        GnssErrorModel(horizontal_white_sigma_m=-0.1)
