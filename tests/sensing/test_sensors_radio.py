"""Radio channel: log-distance path loss, shadowing statistics, sensitivity, RSSI inversion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from testbed.errors import ConfigError
from testbed.io.config import from_mapping
from testbed.sensing.radio import LogDistanceChannel, RadioInputError

Z99 = stats.norm.ppf(0.995)  # two-sided 99 % normal quantile


def test_p0_matches_friis_free_space_in_wavelength_form():
    # Oracle: Friis P_rx = P_tx + 20 log10(λ / (4π d)), written with λ = c/f, independent of the
    # module's 20 log10(4π d f / c) formulation only in form, so check against a hand value too.
    ch = LogDistanceChannel()
    lam = 299_792_458.0 / 5.18e9
    expected = 20.0 + 20.0 * math.log10(lam / (4 * math.pi * 1.0))
    assert ch.p0_dbm == pytest.approx(expected, abs=1e-9)
    assert ch.p0_dbm == pytest.approx(-26.73, abs=0.01)  # 46.73 dB free-space loss at 1 m


def test_mean_power_falls_10n_db_per_decade_and_clips_near_field():
    ch = LogDistanceChannel(exponent=2.3, reference_loss_db=40.0)
    d = np.array([[1.0, 10.0], [100.0, 1000.0]])
    p = ch.mean_rx_power_dbm(d)
    assert p.shape == (2, 2)
    np.testing.assert_allclose(np.diff(p.ravel()), -23.0, atol=1e-12)
    assert p[0, 0] == pytest.approx(20.0 - 40.0)
    # below the minimum distance the power is that of the minimum distance
    np.testing.assert_allclose(ch.mean_rx_power_dbm([0.0, 0.3, 1.0]), ch.p0_dbm)


def test_shadowing_mean_and_sigma_within_99_percent_bounds():
    ch = LogDistanceChannel()
    rng = np.random.default_rng(1)
    n = 10_000
    s = ch.sample_rx_power_dbm(np.full(n, 50.0), rng)
    mu = float(ch.mean_rx_power_dbm(50.0))
    sigma = ch.shadowing_sigma_db
    # mean: standard error σ/√n; sample σ: standard error ≈ σ/√(2(n−1)) (normal data)
    assert abs(s.mean() - mu) < Z99 * sigma / math.sqrt(n)
    assert abs(s.std(ddof=1) - sigma) < Z99 * sigma / math.sqrt(2 * (n - 1))


def test_reception_rate_matches_probability_within_binomial_bounds():
    ch = LogDistanceChannel()
    rng = np.random.default_rng(2)
    n = 10_000
    for d in (300.0, ch.mean_range_m, 800.0):
        p = float(ch.reception_probability(d))
        ok, rssi = ch.transmit(np.full(n, d), rng)
        lo, hi = stats.binom.interval(0.999, n, p)
        assert lo <= ok.sum() <= hi, (d, p, ok.mean())
        assert np.all(rssi[ok] >= ch.sensitivity_dbm)
    assert float(ch.reception_probability(ch.mean_range_m)) == pytest.approx(0.5, abs=1e-9)


def test_range_from_rssi_inverts_mean_and_error_is_lognormal():
    ch = LogDistanceChannel(exponent=2.2)
    d = np.geomspace(1.0, 400.0, 17)
    np.testing.assert_allclose(ch.range_from_rssi(ch.mean_rx_power_dbm(d)), d, rtol=1e-12)
    rng = np.random.default_rng(3)
    d_true = np.full(5000, 40.0)
    ratio = np.log(ch.range_from_rssi(ch.sample_rx_power_dbm(d_true, rng)) / d_true)
    sigma_ln = 5 / math.sqrt(10) * math.log(10) / (10 * 2.2)
    assert ch.sigma_ln_range == pytest.approx(sigma_ln)
    assert stats.kstest(ratio, stats.norm(0.0, sigma_ln).cdf).pvalue > 1e-3


def test_config_from_mapping_and_errors():
    ch = from_mapping(LogDistanceChannel, {"exponent": 2.5, "reference_loss_db": 45.0}, "radio")
    assert ch.p0_dbm == pytest.approx(-25.0)
    with pytest.raises(ConfigError, match="exponent"):
        from_mapping(LogDistanceChannel, {"exponent": 0.0}, "radio")
    with pytest.raises(ConfigError, match="shadowing_sigma_db"):
        LogDistanceChannel(shadowing_sigma_db=-1.0)
    with pytest.raises(RadioInputError, match="distances"):
        LogDistanceChannel().mean_rx_power_dbm([1.0, -2.0])
    with pytest.raises(RadioInputError, match="RSSI"):
        LogDistanceChannel().range_from_rssi(float("nan"))


def test_zero_shadowing_is_a_sharp_range_edge():
    ch = LogDistanceChannel(shadowing_sigma_db=0.0)
    r = ch.mean_range_m
    np.testing.assert_array_equal(ch.reception_probability([0.99 * r, 1.01 * r]), [1.0, 0.0])
