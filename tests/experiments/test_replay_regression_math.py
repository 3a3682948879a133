"""Regression statistics against independent oracles (scipy); the replay's input wiring."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from testbed.experiments.regression import LEVELS, _ks_to_quantiles, build_reference, compare
from testbed.experiments.replay_inputs import PALETTE, colour_name, gnss_position_cov
from testbed.sensing.gnss import GnssErrorModel


def test_ks_to_quantiles_matches_scipy_kstest(rng):
    sample = np.abs(rng.normal(size=3000))
    q = stats.halfnorm.ppf(LEVELS)
    q[-1] = 10.0  # finite top quantile
    ours = _ks_to_quantiles(sample, q)
    ref = stats.kstest(sample, stats.halfnorm.cdf).statistic
    # the reference CDF is linear between quantiles 1 % apart: at most 0.01 away
    assert abs(ours - ref) <= 0.01


def _rows(rng, trials, scale, method="ad_only"):
    rows = []
    for k in range(trials):
        bias = rng.normal(0, 0.2 * scale)  # a per-trial offset: errors correlated within a trial
        for i in range(200):
            rows.append((k, i / 30, method, 10.0, 10.0 + bias + rng.normal(0, scale)))
    return rows


def test_compare_passes_same_distribution_and_fails_a_doubled_sigma(rng):
    ref = build_reference(_rows(rng, 10, 1.0))
    same = compare(_rows(np.random.default_rng(99), 10, 1.0), ref)
    assert all(c.passed for c in same), [str(c) for c in same]
    doubled = compare(_rows(np.random.default_rng(99), 10, 2.0), ref)
    assert not all(c.passed for c in doubled)
    assert {c.quantity for c in doubled if not c.passed} >= {"p50", "p90"}


def test_compare_flags_a_missing_method(rng):
    ref = build_reference(_rows(rng, 3, 1.0, "dpi"))
    checks = compare(_rows(rng, 3, 1.0, "ad_only"), ref)
    assert [c.passed for c in checks] == [False]


@pytest.mark.parametrize("name", sorted(PALETTE))
def test_colour_name_recovers_palette_colours(name):
    rgb = np.asarray(PALETTE[name], float)
    assert colour_name(rgb) == name
    assert colour_name(np.clip(rgb + 12, 0, 255)) == name  # robust to a little light


def test_gnss_covariance_is_bias_plus_white():
    m = GnssErrorModel()
    cov = gnss_position_cov(m)
    assert cov[0, 0] == pytest.approx(m.horizontal_bias_sigma_m**2 + m.horizontal_white_sigma_m**2)
    assert cov[2, 2] == pytest.approx(m.vertical_bias_sigma_m**2 + m.vertical_white_sigma_m**2)
