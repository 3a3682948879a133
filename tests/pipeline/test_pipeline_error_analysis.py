"""The error analysis beside a filter that takes correlated bearing errors as white: its
covariance against the Monte Carlo error of that filter, the filter left bit for bit as without
it, the IMM's analysis against the single model's, and the mapper option end to end."""

import numpy as np
import pytest
from scipy.stats import chi2

from pipeline.errors import InputError
from pipeline.imm import IMMBank, IMMModes
from pipeline.kalman import (
    H_BEACON_POSITION,
    H_POSITION,
    ConstantVelocity,
    CorrelatedRangeError,
    GaussMarkovBias,
    KalmanBank,
    error_jacobian,
    pad_columns,
)
from pipeline.mapper_config import MapperConfig

LAYOUT = CorrelatedRangeError(0.4, 20.0)  # range error (variance 0 here), two cross angles
FAST = CorrelatedRangeError(0.4, 20.0, fast_tau=0.3)  # and the range's fast part


def _white_filter_runs(runs: int, seed: int, analysed: bool, steps: int = 150):
    """A target 12 m away drifting at a velocity drawn from the filter's prior, seen at 30 Hz
    for 5 s; its bearing carries a Gauss–Markov cross-angle error (τ = 20 s, 5 mrad per axis)
    and 1 mrad white noise, its log range a fast Gauss–Markov part (τ = 0.3 s, 1 %) and 0.5 %
    white. The filter folds both correlated errors into R as white; with ``analysed`` its bank
    carries the analysis with the true model (the geometry linearised once: the drift turns
    the line of sight by < 0.1 mrad, so the model is linear and the analysis exact). Returns
    ``(bank, final true positions)``."""
    rng = np.random.default_rng(seed)
    dt, tau, sa, sw, tf, sf = 1 / 30, 20.0, 5e-3, 1e-3, 0.3, 0.01
    p0 = np.array([9.0, 7.0, 3.0])
    v = rng.normal(0, 0.01, (runs, 3))
    a, af = np.exp(-dt / tau), np.exp(-dt / tf)
    G = error_jacobian(p0[None], 4)[0]
    Rw = G[:, :3] @ np.diag([0.005**2, sw**2, sw**2]) @ G[:, :3].T
    cov = np.diag([0.0, sa**2, sa**2, sf**2])  # the correlated errors' stationary covariance
    Rc = G @ cov @ G.T
    c = rng.normal(0, 1, (runs, 4)) * np.sqrt(np.diag(cov))
    bank = KalmanBank(ConstantVelocity(1e-3), analysis=FAST if analysed else None)

    def z_of(c, p):
        return p + c @ G.T + rng.multivariate_normal(np.zeros(3), Rw, runs)

    z = z_of(c, p0)
    P0 = np.zeros((runs, 6, 6))
    P0[:, :3, :3] = Rw + Rc
    P0[:, 3:, 3:] = 1e-4 * np.eye(3)
    x0 = np.hstack([z, np.zeros((runs, 3))])
    if analysed:
        var = np.tile(np.diag(cov), (runs, 1))
        Pa0 = P0.copy()
        Pa0[:, :3, :3] = Rw + Rc
        bank.add(x0, P0, np.zeros(runs), analysis_P0=Pa0, analysis_var=var,
                 analysis_cross=np.tile(-G * var[0], (runs, 1, 1)),
                 analysis_tau=np.tile([1.0, tau, tau, tf], (runs, 1)))
    else:
        bank.add(x0, P0, np.zeros(runs))
    Ha = np.repeat(np.hstack([H_POSITION, G])[None], runs, axis=0)
    decay = np.array([0.0, a, a, af])
    for s in range(1, steps):
        c = decay * c + np.sqrt(1 - decay**2) * np.sqrt(np.diag(cov)) * rng.normal(size=(runs, 4))
        p = p0 + v * (s * dt)
        R = np.repeat((Rw + Rc)[None], runs, axis=0)
        model = (Ha, np.repeat(Rw[None], runs, axis=0)) if analysed else None
        bank.update(np.arange(runs), np.full(runs, s * dt), z_of(c, p), R, H_POSITION,
                    model=model)
    return bank, p


def test_analysis_is_the_monte_carlo_error_covariance_of_the_white_filter():
    """Over 4000 independent runs the sample covariance of the white filter's position error
    matches the analysis covariance (the same for every run: the gains do not depend on the
    data) within 4 standard errors of a sample variance, 4·√(2/N) ≈ 9 %, per diagonal entry;
    the filter's own P is more than 5× too small there. The mean NEES against the analysis
    lies in the 99 % interval of χ²₃ averaged over the runs."""
    runs = 4000
    bank, p = _white_filter_runs(runs, 5, True)
    err = bank.x[:, :3] - p
    Pa = bank.analysis.P[:, :3, :3]
    assert np.ptp(Pa, axis=0).max() < 1e-12 * np.abs(Pa[0]).max()
    C = np.cov(err.T)
    np.testing.assert_allclose(np.diag(C), np.diag(Pa[0]), rtol=4 * np.sqrt(2 / runs))
    assert np.trace(C) > 5 * np.trace(bank.P[0, :3, :3])
    nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(Pa), err)
    lo, hi = chi2.ppf([0.005, 0.995], 3 * runs) / runs
    assert lo <= nees.mean() <= hi, nees.mean()


def test_analysis_leaves_the_filter_bit_for_bit():
    """The same measurements through banks with and without the analysis give the same
    estimates and filter covariances, bit for bit (the analysis only reads the gains)."""
    a, _ = _white_filter_runs(50, 8, True, steps=40)
    b, _ = _white_filter_runs(50, 8, False, steps=40)
    assert a.x.tobytes() == b.x.tobytes() and a.P.tobytes() == b.P.tobytes()


def _biased_bank(analysis, imm: bool = False, sigma=(1.0, 1.0)):
    kw = dict(max_lag=1.0, bias=GaussMarkovBias(50.0), colour=CorrelatedRangeError(3.0),
              analysis=analysis)
    return IMMBank(IMMModes(sigma, (5.0, 1.0)), **kw) if imm else KalmanBank(
        ConstantVelocity(1.0), **kw)


def _drive(bank, seed: int = 3):
    """Births, VD updates with the error model, in-order and late gated beacons, a bias
    reset, frame noise, a coast and a removal on ``bank``; returns it."""
    rng = np.random.default_rng(seed)
    n = 4
    x0 = np.hstack([rng.normal(0, 20, (n, 3)), rng.normal(0, 2, (n, 3))])
    P0 = np.repeat(np.diag([4.0, 4, 4, 1, 1, 1])[None], n, axis=0)
    an = {}
    if bank.analysis is not None:
        an = dict(analysis_var=np.tile([0.02**2, 4e-4, 4e-4], (n, 1)))
    bank.add(x0, P0, np.zeros(n), bias_var=np.full((n, 3), 4.0),
             colour_var=np.full(n, 0.02**2), **an)
    rows = np.arange(n)
    for k in range(1, 13):
        t = k * 0.1
        x, _ = bank.predicted(rows, t)
        q = x[:, :3] + rng.normal(0, 0.3, (n, 3))
        H = pad_columns(np.hstack([np.eye(3), np.zeros((3, 6))]), bank.dim)
        H = np.repeat(H[None], n, axis=0)
        H[:, :, -1] = q
        R = np.repeat(np.eye(3)[None] * 0.05, n, axis=0)
        model = None
        if bank.analysis is not None:
            Ha = np.concatenate([H, np.zeros((n, 3, 2))], axis=2)
            Ha[:, :, -3:] = error_jacobian(q, 3)
            model = (Ha, R * 0.5)
        bank.update(rows, np.full(n, t), q, R, H, check=False,
                    **({} if model is None else {"model": model}))
        if k % 3 == 0:  # beacons, one of them late, one far off (gated)
            zb = x[:, :3] + rng.normal(0, 1, (n, 3))
            zb[1] += 100.0
            tb = np.full(n, t - 0.05)
            tb[0] = t - 0.25
            bank.update_gated(rows, tb, zb, np.repeat(np.eye(3)[None], n, axis=0),
                              pad_columns(H_BEACON_POSITION, bank.dim), gate=16.0)
        if k == 6:
            bank.reset_bias(np.array([2]), np.full((1, 3), 9.0))
            bank.add_frame_noise(0.01 * np.eye(3))
    bank.predict_to(rows, 1.5)
    bank.remove(np.array([True, False, True, True]))
    return bank


@pytest.mark.parametrize("imm", [False, True])
def test_analysis_leaves_the_filter_bit_for_bit_through_every_bank_call(imm):
    """VD updates, gated and late beacons, bias resets, frame noise, coasting and removal:
    the KalmanBank's and the IMM's estimates, covariances and mode probabilities are those
    without the analysis, bit for bit; the analysis covariance stays symmetric positive
    definite and its estimate is the filter's, zero-padded."""
    a = _drive(_biased_bank(LAYOUT, imm, sigma=(0.5, 6.0)))
    b = _drive(_biased_bank(None, imm, sigma=(0.5, 6.0)))
    for name in ("x", "P", "t") + (("mu",) if imm else ()):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    Pa = a.error_estimate()[1]
    assert Pa.shape == (3, 12, 12)
    np.testing.assert_array_equal(Pa, np.swapaxes(Pa, 1, 2))
    assert (np.linalg.eigvalsh(Pa) > 0).all()
    np.testing.assert_array_equal(a.error_estimate()[0][:, :10], a.estimate()[0])


def test_imm_analysis_with_equal_modes_is_the_single_model_analysis():
    """An IMM whose two modes have the same σ_a is the single CV filter: its mixture's
    analysis covariance is the KalmanBank's (to round-off), through every bank call."""
    a = _drive(_biased_bank(LAYOUT, imm=True, sigma=(1.0, 1.0)))
    b = _drive(_biased_bank(LAYOUT, imm=False))
    np.testing.assert_allclose(a.error_estimate()[1], b.error_estimate()[1], rtol=1e-9,
                               atol=1e-12)
    for u, v in zip(a.predicted_error(np.arange(3), 2.0), b.predicted_error(np.arange(3), 2.0),
                    strict=True):
        np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-12)


def test_late_measurement_analysis_is_exact_without_process_noise():
    """Without process noise (σ_a → 0, the error states constant) a measurement fused late by
    retrodiction leaves the analysis where fusing it in order and predicting would."""
    lay = CorrelatedRangeError(1e12, 1e12)

    def bank():
        b = KalmanBank(ConstantVelocity(1e-9), max_lag=1.0, analysis=lay)
        b.add(np.array([[10.0, 5, 2, 1, 0, 0]]), np.diag([4.0, 4, 4, 1, 1, 1])[None],
              np.zeros(1), analysis_var=np.array([[0.0, 1e-4, 1e-4]]))
        return b

    q = np.array([[10.5, 5.0, 2.0]])
    Ha = np.hstack([H_POSITION, error_jacobian(q, 3)[0]])[None]
    R = np.eye(3)[None] * 0.1
    late, ordered = bank(), bank()
    late.predict_to(np.array([0]), 1.0)
    late.update(np.array([0]), np.array([0.5]), q, R, H_POSITION, model=(Ha, R))
    ordered.update(np.array([0]), np.array([0.5]), q, R, H_POSITION, model=(Ha, R))
    ordered.predict_to(np.array([0]), 1.0)
    assert late.late == 1
    np.testing.assert_allclose(late.analysis.P, ordered.analysis.P, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(late.x, ordered.x, rtol=1e-9)


def test_analysis_refuses_layouts_it_cannot_carry():
    with pytest.raises(InputError, match="analysis"):
        KalmanBank(analysis=CorrelatedRangeError(1.0))  # no bearing states
    with pytest.raises(InputError, match="analysis"):
        KalmanBank(colour=CorrelatedRangeError(1.0, 2.0), analysis=LAYOUT)
    with pytest.raises(InputError, match="vd_error_analysis"):
        MapperConfig(vd_error_analysis=True)
    with pytest.raises(InputError, match="vd_error_analysis"):
        MapperConfig(vd_error_analysis=True, vd_angle_error_tau=5.0,
                     vd_angle_error_covariance_only=True)


def test_the_range_fast_part_leaves_the_white_r_for_the_analysis():
    """A point's declared fast range part is removed from the white R the analysis uses
    (σ² − (r σ_f)²) and declared as its fourth state (variance σ_f², the point's τ), seen
    through ``q``; the filter's own R keeps it. Bad declarations are refused."""
    from pipeline.pids import VDPID, PolarMeasurement
    from pipeline.step_input import correlated_variances, vd_batch

    pm = PolarMeasurement(20.0, 0.3, 0.1, 0.5, 1e-3, 1e-3, range_bias_sigma=0.02,
                          angle_bias_sigma=(2e-3, 2e-3), range_fast_sigma=0.015,
                          range_fast_tau=0.25)
    assert pm.white_sigma_r(True, True) == pytest.approx(0.4, rel=1e-12)
    assert pm.white_sigma_r(True, False) == pm.sigma_r
    assert pm.white_sigma_r(False, False) == pm.total_sigma_r
    var, tau = correlated_variances(pm, FAST)
    assert var[3] == pytest.approx(0.015**2) and tau[3] == 0.25
    assert correlated_variances(pm, LAYOUT)[0] == var[:3]
    plain = PolarMeasurement(20.0, 0.3, 0.1, 0.4, 1e-3, 1e-3, range_bias_sigma=0.02,
                             angle_bias_sigma=(2e-3, 2e-3))
    R_fast = vd_batch([VDPID(t=0.0, polar=pm)], "mucm", FAST)[1]
    R_plain = vd_batch([VDPID(t=0.0, polar=plain)], "mucm", LAYOUT)[1]
    np.testing.assert_allclose(R_fast, R_plain, rtol=1e-12)
    assert vd_batch([VDPID(t=0.0, polar=pm)], "mucm", LAYOUT)[1].tobytes() == \
        vd_batch([VDPID(t=0.0, polar=PolarMeasurement(
            20.0, 0.3, 0.1, 0.5, 1e-3, 1e-3, range_bias_sigma=0.02,
            angle_bias_sigma=(2e-3, 2e-3)))], "mucm", LAYOUT)[1].tobytes()
    q = np.array([[3.0, -4.0, 2.0]])
    np.testing.assert_array_equal(error_jacobian(q, 4)[0, :, 3], q[0])
    np.testing.assert_array_equal(error_jacobian(q, 4)[..., :3], error_jacobian(q, 3))
    for fs, ft in ((0.015, None), (0.03, 0.25), (-0.01, 0.25), (0.01, 0.0)):
        with pytest.raises(InputError, match="range_fast_sigma"):
            PolarMeasurement(20.0, 0.3, 0.1, 0.5, 1e-3, 1e-3, range_fast_sigma=fs,
                             range_fast_tau=ft)
    with pytest.raises(InputError, match="fast_tau"):
        CorrelatedRangeError(1.0, fast_tau=0.3)


def test_mapper_analysis_carries_the_fast_part():
    """With ``vd_error_analysis`` the analysis layout has the bearing and the fast part."""
    from pipeline.mapper import ANALYSIS_FAST_TAU, DPIMapper

    m = DPIMapper(MapperConfig(vd_error_tau=10.0, vd_angle_error_tau=10.0,
                               vd_error_analysis=True))
    layout = m.store.bank.analysis.layout
    assert layout.size == 4 and layout.fast_tau == ANALYSIS_FAST_TAU
    assert m.store.bank.colour == CorrelatedRangeError(10.0)
