"""MUCM conversion: Monte Carlo in the measurement-conditioned sense (Duan et al. 2004).

Oracle: fix a measurement (r_m, θ_m, φ_m); the true value is measurement minus a Gaussian error,
so draw 10⁵ errors, form the true Cartesian points and compare their sample mean and covariance
with the converted point p and its R. Tolerances are 5 standard errors, the standard errors
estimated from the same draws (of the mean: sqrt(var/N); of a covariance entry:
sqrt(var((x_i-μ_i)(x_j-μ_j))/N)), so a correct formula fails with probability < 1e-5 per check.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.mucm import convert, to_polar

N_DRAWS = 100_000
# (r [m], θ, φ [rad], σ_r [m], σ_θ, σ_φ [rad]); σ_θ ≠ σ_φ and large enough for λ to matter
GEOMETRIES = [
    (50.0, 0.3, 0.2, 1.0, 0.15, 0.05),
    (20.0, 2.0, -0.4, 0.3, 0.05, 0.2),
    (100.0, -1.2, 0.8, 5.0, 0.2, 0.1),
    (30.0, 0.0, 0.1, 0.5, 0.1, 0.03),  # θ = 0: where the printed R(2,2) is most wrong
]


def _truth_draws(geom, seed):
    r, th, ph, sr, st, sp = geom
    rng = np.random.default_rng(seed)
    rt = r - rng.normal(0, sr, N_DRAWS)
    tt = th - rng.normal(0, st, N_DRAWS)
    pt = ph - rng.normal(0, sp, N_DRAWS)
    return np.stack([rt * np.cos(pt) * np.cos(tt), rt * np.cos(pt) * np.sin(tt),
                     rt * np.sin(pt)], axis=1)


def _stats(x):
    mu = x.mean(axis=0)
    d = x - mu
    cov = d.T @ d / (len(x) - 1)
    se_mu = np.sqrt(np.diag(cov) / len(x))
    prod = d[:, :, None] * d[:, None, :]
    se_cov = prod.std(axis=0) / np.sqrt(len(x))
    return mu, cov, se_mu, se_cov


@pytest.mark.parametrize("k", range(len(GEOMETRIES)))
def test_mucm_is_unbiased_and_consistent_given_the_measurement(k):
    geom = GEOMETRIES[k]
    mu, cov, se_mu, se_cov = _stats(_truth_draws(geom, seed=k))
    p, R = convert(*geom)
    assert np.all(np.abs(p - mu) < 5 * se_mu), (p, mu, se_mu)
    assert np.all(np.abs(R - cov) < 5 * se_cov + 1e-12), (R, cov)


def test_paper_variant_is_biased_and_its_printed_r22_is_wrong():
    # Finding documented in pipeline.mucm: the printed point divides by λ (biased given the
    # measurement, by (1/λθλφ - λθλφ) r cos... in x, y and by (1/λθ - λφ) r sinφ in z), and the
    # printed R(2,2) has the wrong sign on λ'_θ cos 2θ.
    geom = GEOMETRIES[0]
    mu, _cov, se_mu, _se_cov = _stats(_truth_draws(geom, seed=0))
    p, _R = convert(*geom, variant="paper")
    z = np.abs(p - mu) / se_mu
    assert z.max() > 20, z
    r, th, ph, _sr, st, sp = geom
    lt, lp = np.exp(-st**2 / 2), np.exp(-sp**2 / 2)
    expected_bias = np.array([(1 / (lt * lp) - lt * lp) * r * np.cos(ph) * np.cos(th),
                              (1 / (lt * lp) - lt * lp) * r * np.cos(ph) * np.sin(th),
                              (1 / lt - lp) * r * np.sin(ph)])
    assert np.all(np.abs((p - mu) - expected_bias) < 5 * se_mu)
    geom0 = GEOMETRIES[3]
    _mu0, cov0, _, se0 = _stats(_truth_draws(geom0, seed=3))
    _, R0 = convert(*geom0, variant="paper")
    assert abs(R0[1, 1] - cov0[1, 1]) > 100 * se0[1, 1]
    off_r22 = np.ones((3, 3), bool)
    off_r22[1, 1] = False
    assert np.all((np.abs(R0 - cov0) < 5 * se0 + 1e-12)[off_r22])


def test_standard_matches_mucm_for_small_noise_and_vectorises():
    rng = np.random.default_rng(1)
    n = 50
    r = rng.uniform(5, 200, n)
    th = rng.uniform(-np.pi, np.pi, n)
    ph = rng.uniform(-1.2, 1.2, n)
    p, R = convert(r, th, ph, 0.1, 1e-4, 2e-4)
    ps, Rs = convert(r, th, ph, 0.1, 1e-4, 2e-4, variant="standard")
    assert p.shape == (n, 3) and R.shape == (n, 3, 3)
    # λ - 1 ~ σ²/2 ~ 2e-8: points agree to r·2e-8; covariances to second order in σ
    np.testing.assert_allclose(p, ps, atol=1e-5)
    np.testing.assert_allclose(R, Rs, atol=1e-5 * np.abs(Rs).max())
    r2, th2, ph2 = to_polar(ps)
    np.testing.assert_allclose(np.c_[r2, th2, ph2], np.c_[r, th, ph], atol=1e-9)
    for i in (0, 7):
        p1, R1 = convert(r[i], th[i], ph[i], 0.1, 1e-4, 2e-4)
        np.testing.assert_allclose(p1, p[i])
        np.testing.assert_allclose(R1, R[i])
    assert np.all(np.linalg.eigvalsh(R) > -1e-9)


@pytest.mark.parametrize(
    "args",
    [
        (np.nan, 0, 0, 1, 0.1, 0.1),
        (10, 0, 0, -1, 0.1, 0.1),
        (10, 0, 0, 1, 0.1, -0.1),
        ([1, 2], [0, 1, 2], 0, 1, 0.1, 0.1),
        (np.ones((2, 2)), 0, 0, 1, 0.1, 0.1),
        (-1, 0, 0, 1, 0.1, 0.1),
    ],
)
def test_bad_input_raises(args):
    with pytest.raises(InputError):
        convert(*args)
    with pytest.raises(InputError, match="variant"):
        convert(1, 0, 0, 1, 0.1, 0.1, variant="ucm")
