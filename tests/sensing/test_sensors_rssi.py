"""RSSI calibration and ranging: OLS against scipy, parameter recovery and coverage, log-normal
ranging error, the calibrate-rssi command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

from testbed.errors import ConfigError
from testbed.sensing.radio import LogDistanceChannel
from testbed.sensing.rssi_ranging import CalibrationPlan, fit_log_distance, simulate_calibration

CHANNEL = LogDistanceChannel(exponent=2.2, reference_loss_db=45.0)  # P0 = −25 dBm


def test_fit_matches_scipy_linregress():
    data = simulate_calibration(CHANNEL, CalibrationPlan(), np.random.default_rng(0))
    fit = fit_log_distance(data.distance_m, data.rssi_dbm)
    ref = stats.linregress(-10 * np.log10(data.distance_m), data.rssi_dbm)
    assert fit.p0_dbm == pytest.approx(ref.intercept, abs=1e-9)
    assert fit.exponent == pytest.approx(ref.slope, abs=1e-12)
    assert fit.p0_se_db == pytest.approx(ref.intercept_stderr, rel=1e-9)
    assert fit.exponent_se == pytest.approx(ref.stderr, rel=1e-9)
    assert data.lost == 0 and fit.n_samples == 400


def test_standard_errors_cover_the_truth_at_the_stated_rate():
    # Over 300 seeds, |estimate − truth| ≤ 2 s.e. must hold with probability P(|t_{N−2}| ≤ 2)
    # (≈ 95.4 %); the count must fall in that binomial's 99.9 % interval.
    plan, seeds = CalibrationPlan(), 300
    hits_p0 = hits_n = 0
    sig = []
    for s in range(seeds):
        d = simulate_calibration(CHANNEL, plan, np.random.default_rng(1000 + s))
        f = fit_log_distance(d.distance_m, d.rssi_dbm)
        hits_p0 += abs(f.p0_dbm - CHANNEL.p0_dbm) <= 2 * f.p0_se_db
        hits_n += abs(f.exponent - CHANNEL.exponent) <= 2 * f.exponent_se
        sig.append(f.sigma_db)
    p = 1 - 2 * stats.t.sf(2.0, plan.steps * plan.beacons_per_step - 2)
    lo, hi = stats.binom.interval(0.999, seeds, p)
    assert lo <= hits_p0 <= hi and lo <= hits_n <= hi, (hits_p0, hits_n, lo, hi)
    # residual σ: mean of s over seeds within 99.9 % of the true σ (s.e. ≈ σ/√(2N) per seed)
    se = CHANNEL.shadowing_sigma_db / math.sqrt(2 * 400) / math.sqrt(seeds)
    assert abs(np.mean(sig) - CHANNEL.shadowing_sigma_db) < 3.3 * se + 0.002  # + E[s] < σ bias


def test_ranging_error_is_lognormal_with_the_predicted_sigma():
    rng = np.random.default_rng(5)
    big = CalibrationPlan(beacons_per_step=1000)  # 20 000 samples: parameter error negligible
    cal = simulate_calibration(CHANNEL, big, rng)
    fit = fit_log_distance(cal.distance_m, cal.rssi_dbm)
    d = rng.uniform(3.0, 90.0, 2000)
    log_ratio = np.log(fit.range_m(CHANNEL.sample_rx_power_dbm(d, rng)) / d)
    sigma_ln = CHANNEL.shadowing_sigma_db * math.log(10) / (10 * CHANNEL.exponent)
    # mean: s.e. of the sample mean plus the fit's own (delta-method) uncertainty
    se_mean = math.sqrt(sigma_ln**2 / d.size + float(np.max(fit.log_range_se(-60.0))) ** 2)
    assert abs(log_ratio.mean()) < 3.3 * se_mean
    assert abs(log_ratio.std(ddof=1) - sigma_ln) < 3.3 * sigma_ln / math.sqrt(2 * d.size)
    assert stats.kstest(log_ratio, stats.norm(0.0, sigma_ln).cdf).pvalue > 1e-3
    # fitted σ_ln = s·ln10/(10 n̂): with Gaussian residuals s and n̂ are independent; the
    # relative s.e. of s is 1/√(2(N−2)) (chi distribution, N − 2 degrees of freedom), that of n̂
    # its own s.e./n̂, so rel s.e.(σ̂_ln) = √(1/(2(N−2)) + (se_n/n̂)²) ≈ 0.5 % for N = 20 000;
    # tolerance 3.3 s.e. (two-sided 99.9 %; the old 5 % was ~10 s.e.).
    rel_se = math.sqrt(1 / (2 * (fit.n_samples - 2)) + (fit.exponent_se / fit.exponent) ** 2)
    assert fit.sigma_ln == pytest.approx(sigma_ln, rel=3.3 * rel_se)


def test_delta_method_range_se_matches_monte_carlo():
    # spread of ln d̂ at a fixed RSSI across independent calibrations vs the delta method
    plan = CalibrationPlan()
    lr, ses = [], []
    for s in range(300):
        d = simulate_calibration(CHANNEL, plan, np.random.default_rng(5000 + s))
        f = fit_log_distance(d.distance_m, d.rssi_dbm)
        lr.append(math.log(float(f.range_m(-70.0))))
        ses.append(float(f.log_range_se(-70.0)))
    # the s.d. of 300 draws is within ±3.3/√600 ≈ ±13 % of the truth at 99.9 %
    assert np.std(lr, ddof=1) == pytest.approx(np.mean(ses), rel=0.15)


def test_fit_rejects_bad_input():
    with pytest.raises(ConfigError, match="distinct"):
        fit_log_distance([5.0, 5.0, 5.0], [-50.0, -51.0, -52.0])
    with pytest.raises(ConfigError, match="RSSI values"):
        fit_log_distance([1.0, 2.0], [-50.0])
    with pytest.raises(ConfigError, match="> 0"):
        fit_log_distance([0.0, 2.0, 3.0], [-50.0, -51.0, -52.0])
    with pytest.raises(ConfigError, match="max_distance_m"):
        CalibrationPlan(min_distance_m=10.0, max_distance_m=5.0)


@pytest.mark.slow
def test_calibrate_rssi_command_writes_fit_and_plot(tmp_path):
    from testbed.cli import main

    assert main(["calibrate-rssi", "--out", str(tmp_path), "--seed", "3"]) == 0
    fit = json.loads((tmp_path / "rssi_fit.json").read_text())
    truth = fit["truth"]
    assert abs(fit["p0_dbm"] - truth["p0_dbm"]) < 4 * fit["p0_se_db"]
    assert abs(fit["exponent"] - truth["exponent"]) < 4 * fit["exponent_se"]
    assert fit["n_samples"] + fit["lost"] == 400
    png = (tmp_path / "rssi_vs_distance.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    again = tmp_path / "again"
    assert main(["calibrate-rssi", "--out", str(again), "--seed", "3"]) == 0
    assert json.loads((again / "rssi_fit.json").read_text())["p0_dbm"] == fit["p0_dbm"]
