"""Student-t measurement noise for the camera's VD points (``MapperConfig.camera_outlier_dof``).

Oracles: the exact posterior mean of a scalar Gaussian prior under a Student-t likelihood, by
quadrature on a grid (scipy's t density), for the weight's maths; Monte Carlo on the mapper
itself, against the same mapper with Gaussian noise, for the wiring."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import stats

from pipeline.errors import InputError
from pipeline.mapper import DPIMapper
from pipeline.mapper_config import MapperConfig
from pipeline.pids import VDPID, ObserverState, PolarMeasurement
from pipeline.robust import student_t_weight

NU = 4.0


def _scalar_draws(noise: str, n: int = 20000, seed: int = 1):
    """Prior x ~ N(0, 1), y = x + e with e ~ t_ν (unit scale) or N(0, 1)."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 1.0, n)
    e = (stats.t.rvs(NU, size=n, random_state=rng) if noise == "t"
         else rng.normal(0.0, 1.0, n))
    return x, x + e


def _estimates(y, exact: bool = True):
    """The Kalman mean, the weighted one (R / w, P = R = 1) and the exact posterior mean (a
    1201-point grid over ±8 prior σ; the t density's constant cancels in the ratio)."""
    kalman = 0.5 * y
    w = student_t_weight(y ** 2 / 2.0, NU, 1)
    robust = y / (1.0 + 1.0 / w)
    if not exact:
        return kalman, robust, None
    grid = np.linspace(-8.0, 8.0, 1201)
    prior = stats.norm.pdf(grid)
    post = np.empty_like(y)
    for i in range(0, y.size, 4000):
        lik = (1.0 + (y[i:i + 4000, None] - grid) ** 2 / NU) ** (-(NU + 1) / 2) * prior
        post[i:i + 4000] = (lik * grid).sum(1) / lik.sum(1)
    return kalman, robust, post


def _paired(a, b, x):
    """Mean of the paired squared-error difference a − b and its standard error."""
    d = (a - x) ** 2 - (b - x) ** 2
    return d.mean(), d.std(ddof=1) / np.sqrt(d.size)


def test_weight_is_the_students_t_expectation_capped_at_one():
    d2 = np.array([0.0, 3.0, 4.0, 100.0])
    w = student_t_weight(d2, NU, 3)
    np.testing.assert_allclose(w, [1.0, 1.0, 7.0 / 8.0, 7.0 / 104.0])


def test_weighted_mean_is_the_exact_posterior_mean_under_t_noise():
    """Under t noise the weighted update's MSE is the exact posterior's within 2 % (measured:
    0.4 %), plus 4 paired standard errors; the Kalman mean's is above it by 22 % (measured;
    its paired standard error is 2 % of the MSE): refused below 10 % after 4 of them."""
    x, y = _scalar_draws("t")
    kalman, robust, exact = _estimates(y)
    mse_exact = np.mean((exact - x) ** 2)
    diff, se = _paired(robust, exact, x)
    assert diff <= 0.02 * mse_exact + 4 * se
    diff_k, se_k = _paired(kalman, exact, x)
    assert diff_k - 4 * se_k >= 0.10 * mse_exact


def test_weighted_mean_costs_little_under_gaussian_noise():
    """With Gaussian noise the cap keeps the Kalman gain wherever d² ≤ 1; the MSE is above
    the Kalman filter's by 3.6 % (measured); refused above 6 % plus 4 paired standard errors."""
    x, y = _scalar_draws("gauss")
    kalman, robust, _ = _estimates(y, exact=False)
    diff, se = _paired(robust, kalman, x)
    assert diff <= 0.06 * np.mean((kalman - x) ** 2) + 4 * se


def _mapper_mse(dof, noise: str, seed: int, source: str = "camera", frames: int = 60):
    """Mean squared position error after the first second of a mapper's track of a static
    target 20 m ahead, seen at 30 Hz with unit-scale noise 0.3 m per axis (t₃ or Gaussian)."""
    rng = np.random.default_rng(seed)
    m = DPIMapper(MapperConfig(camera_outlier_dof=dof))
    target, sq, tracks = np.array([20.0, 0.0, 0.0]), [], []
    for k in range(frames):
        t = k / 30.0
        e = 0.3 * (stats.t.rvs(3, size=3, random_state=rng) if noise == "t"
                   else rng.normal(size=3))
        tracks = m.step(t, ObserverState(t, np.zeros(3), np.zeros(3), 0.0),
                        [VDPID(t, position=target + e, position_cov=np.eye(3) * 0.09,
                               source=source)])
        if k >= 30:
            best = max(tracks, key=lambda tr: tr.hits)
            sq.append(np.sum((best.position - target) ** 2))
    return float(np.mean(sq)), tracks


@pytest.mark.parametrize("noise,bound", [("t", 0.93), ("gauss", 1.07)])
def test_mapper_with_t_noise_tracks_better_and_with_gaussian_noise_no_worse(noise, bound):
    """20 seeded runs each way. Measured on 40: MSE ratio 0.82 under t₃ noise (paired log
    ratio −0.24, standard error 0.057 on 20 runs) and 0.98 under Gaussian noise (standard
    error 0.022): the bounds are the measured ratio plus three standard errors."""
    pairs = np.array([[_mapper_mse(d, noise, s)[0] for d in (None, NU)] for s in range(20)])
    assert pairs[:, 1].mean() / pairs[:, 0].mean() <= bound


def test_radar_points_stay_gaussian():
    """Only camera points are weighted: a radar-fed mapper gives the same tracks bit for bit."""
    _, plain = _mapper_mse(None, "t", 3, source="radar", frames=40)
    _, robust = _mapper_mse(NU, "t", 3, source="radar", frames=40)
    assert len(plain) == len(robust)
    for a, b in zip(plain, robust, strict=True):
        assert np.array_equal(a.x, b.x) and np.array_equal(a.P, b.P)


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), True, "4"])
def test_bad_degrees_of_freedom_are_refused(bad):
    with pytest.raises(InputError, match="camera_outlier_dof"):
        MapperConfig(camera_outlier_dof=bad)


def test_the_option_survives_a_config_copy():
    c = dataclasses.replace(MapperConfig(), camera_outlier_dof=NU)
    assert DPIMapper(c).vd_updater.outlier_dof == NU


def _polar_track(dof, analysis: bool, jump: float = 1.5):
    """The track of a static target 10 m ahead seen in polar points with a range-error state
    (and, with ``analysis``, the error analysis); the last of 61 frames reads ``jump`` × r."""
    rng = np.random.default_rng(5)
    m = DPIMapper(MapperConfig(vd_error_tau=10.0, vd_angle_error_tau=10.0 if analysis else None,
                               vd_error_analysis=analysis, camera_outlier_dof=dof))
    out = []
    for k in range(61):
        t = k / 30.0
        r = 10.0 * np.exp(rng.normal(0.0, 0.02)) * (jump if k == 60 else 1.0)
        pm = PolarMeasurement(r, 0.0, 0.0, 0.2, 0.002, 0.002, range_bias_sigma=0.1,
                              angle_bias_sigma=(0.002, 0.002), range_bias_tau=10.0)
        tracks = m.step(t, ObserverState(t, np.zeros(3), np.zeros(3), 0.0), [VDPID(t, polar=pm)])
        out.append(max(tracks, key=lambda tr: tr.hits))
    return out


def test_a_box_of_half_the_target_moves_the_track_by_its_weight():
    """One frame reading the range 50 % long, NIS ≈ 400 against the filter's prediction. In one
    dimension the gain with R / w is w·S / (w·HPHᵀ + R) of the Gaussian gain: between w and
    w·S/R (S/R < 2 here, the prior's range σ below the white σ). Measured: 0.031 of the
    Gaussian move, w = 0.017. The error analysis leaves the weighted estimates as they are."""
    gauss, robust = _polar_track(None, True), _polar_track(NU, True)
    w = float(student_t_weight(np.array([robust[-1].nis]), NU, 3)[0])
    assert robust[-1].nis > 100.0
    ratio = (robust[-1].x[0] - robust[-2].x[0]) / (gauss[-1].x[0] - gauss[-2].x[0])
    assert w <= ratio <= 2.0 * w
    plain = _polar_track(NU, False)
    assert all(np.array_equal(a.x, b.x) for a, b in zip(robust, plain, strict=True))
