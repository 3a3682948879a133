"""Batched CV Kalman filter: filterpy as the reference, NEES consistency, out-of-order handling."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from pipeline.errors import InputError, OutOfOrderError
from pipeline.kalman import (
    H_BEACON_POSITION,
    H_POSITION,
    H_STATE,
    H_VD_BIASED,
    ConstantVelocity,
    GaussMarkovBias,
    KalmanBank,
)
from pipeline.mucm import convert, to_polar


def _filterpy(x0, P0, sigma_a):
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.x = x0.copy()
    kf.P = P0.copy()
    kf.H = H_POSITION.copy()
    return kf


def _fp_predict(kf, dt, sigma_a):
    F = np.eye(6)
    F[:3, 3:] = dt * np.eye(3)
    Q = Q_discrete_white_noise(dim=2, dt=dt, var=sigma_a**2, block_size=3, order_by_dim=False)
    kf.predict(F=F, Q=Q)


def test_bank_matches_filterpy_on_the_same_inputs():
    rng = np.random.default_rng(0)
    n, sigma_a = 12, 1.5
    bank = KalmanBank(ConstantVelocity(sigma_a))
    x0 = rng.normal(0, 10, (n, 6))
    A = rng.normal(0, 1, (n, 6, 6))
    P0 = A @ np.swapaxes(A, 1, 2) + np.eye(6)
    bank.add(x0, P0, np.zeros(n))
    ref = [_filterpy(x0[k], P0[k], sigma_a) for k in range(n)]
    t_ref = np.zeros(n)
    for step in range(20):
        idx = np.sort(rng.choice(n, size=rng.integers(1, n + 1), replace=False))
        t = step * 0.1 + rng.uniform(0, 0.05, idx.size)
        use_state = step % 3 == 0
        H = H_STATE if use_state else H_POSITION
        m = H.shape[0]
        z = rng.normal(0, 10, (idx.size, m))
        B = rng.normal(0, 1, (idx.size, m, m))
        R = B @ np.swapaxes(B, 1, 2) + 0.1 * np.eye(m)
        bank.update(idx, t, z, R, H)
        for r, k in enumerate(idx):
            _fp_predict(ref[k], t[r] - t_ref[k], sigma_a)
            ref[k].update(z[r], R=R[r], H=H)
            t_ref[k] = t[r]
    np.testing.assert_allclose(bank.x, np.array([kf.x.ravel() for kf in ref]), rtol=1e-9,
                               atol=1e-9)
    np.testing.assert_allclose(bank.P, np.array([kf.P for kf in ref]), rtol=1e-9, atol=1e-9)


def test_nees_is_consistent_on_constant_velocity_targets():
    """M runs of a CV target seen by a camera/range sensor (MUCM-converted, 10 Hz) and by GNSS
    beacons (1 Hz). The truth follows the filter's own model (piecewise-constant white
    acceleration, σ_a), so the run-averaged NEES at each step is χ²(6M)/M distributed; its mean
    over steps must lie in the two-sided 95 % interval of χ²(6M)/M, and at least 90 % of the
    single steps (each a 95 % interval) too."""
    rng = np.random.default_rng(7)
    M, steps, dt, sa = 200, 60, 0.1, 1.0
    s_r, s_t, s_p = 1.0, np.deg2rad(0.3), np.deg2rad(0.3)
    gnss = np.diag([3.0**2, 3.0**2, 5.0**2])
    model = ConstantVelocity(sa)
    pos = rng.uniform(-80, 80, (M, 3)) + np.array([0, 0, 40.0])
    vel = rng.normal(0, 5.0, (M, 3))
    truth = np.hstack([pos, vel])
    r, th, ph = to_polar(pos)
    nr, nt, np_ = r + rng.normal(0, s_r, M), th + rng.normal(0, s_t, M), ph + rng.normal(0, s_p, M)
    z, R = convert(nr, nt, np_, s_r, s_t, s_p)
    bank = KalmanBank(model)
    P0 = np.zeros((M, 6, 6))
    P0[:, :3, :3] = R
    P0[:, 3:, 3:] = 25.0 * np.eye(3)
    bank.add(np.hstack([z, np.zeros((M, 3))]), P0, np.zeros(M))
    G = np.vstack([dt**2 / 2 * np.eye(3), dt * np.eye(3)])  # Q = σ_a² G Gᵀ (filterpy's Q)
    anees = []
    idx = np.arange(M)
    for k in range(1, steps + 1):
        t = k * dt
        truth = truth @ model.transition(np.array([dt]))[0].T + rng.normal(0, sa, (M, 3)) @ G.T
        r, th, ph = to_polar(truth[:, :3])
        nr = r + rng.normal(0, s_r, M)
        nt, np_ = th + rng.normal(0, s_t, M), ph + rng.normal(0, s_p, M)
        z, R = convert(nr, nt, np_, s_r, s_t, s_p)
        bank.update(idx, t, z, R)
        if k % 10 == 0:
            zg = truth[:, :3] + rng.multivariate_normal(np.zeros(3), gnss, M)
            bank.update(idx, t, zg, np.broadcast_to(gnss, (M, 3, 3)).copy())
        e = bank.x - truth
        anees.append(np.einsum("ni,nij,nj->n", e, np.linalg.inv(bank.P), e).mean())
    anees = np.array(anees[10:])
    lo, hi = chi2.ppf([0.025, 0.975], 6 * M) / M
    assert lo < anees.mean() < hi, (anees.mean(), lo, hi)
    assert np.mean((anees > lo) & (anees < hi)) >= 0.9


def test_out_of_order_is_counted_or_raised():
    bank = KalmanBank()
    bank.add(np.zeros((2, 6)), np.broadcast_to(np.eye(6), (2, 6, 6)), np.array([1.0, 1.0]))
    z, R = np.zeros((2, 3)), np.broadcast_to(np.eye(3), (2, 3, 3))
    ok = bank.update(np.array([0, 1]), np.array([0.5, 1.5]), z, R)
    assert ok.tolist() == [False, True] and bank.rejected == 1
    assert bank.t.tolist() == [1.0, 1.5]
    strict = KalmanBank(strict=True)
    strict.add(np.zeros((1, 6)), np.eye(6)[None], np.array([2.0]))
    with pytest.raises(OutOfOrderError):
        strict.update(np.array([0]), np.array([1.0]), z[:1], R[:1])


def test_bad_input_raises():
    bank = KalmanBank()
    bank.add(np.zeros((1, 6)), np.eye(6)[None], np.array([0.0]))
    with pytest.raises(InputError):
        bank.update(np.array([0]), np.array([1.0]), np.full((1, 3), np.nan), np.eye(3)[None])
    with pytest.raises(InputError):
        bank.update(np.array([0]), np.array([1.0]), np.zeros((1, 3)), -np.eye(3)[None])
    with pytest.raises(InputError):
        bank.update(np.array([0, 0]), np.array([1.0, 1.0]), np.zeros((2, 3)),
                    np.broadcast_to(np.eye(3), (2, 3, 3)))
    with pytest.raises(InputError):
        bank.add(np.zeros((1, 5)), np.eye(6)[None], np.array([0.0]))
    with pytest.raises(InputError):
        ConstantVelocity(-1.0)


def test_process_noise_is_filterpys_q_discrete_white_noise():
    model = ConstantVelocity(1.7)
    dts = np.array([0.01, 0.1, 1.0, 2.5])
    for dt, Q in zip(dts, model.noise(dts), strict=True):
        ref = Q_discrete_white_noise(dim=2, dt=dt, var=1.7**2, block_size=3, order_by_dim=False)
        np.testing.assert_allclose(Q, ref, rtol=1e-12)


def test_update_gated_leaves_outliers_alone():
    # P = I and R = I: S = 2 I, so NIS = |ν|² / 2; gate 11.34 (χ²₃ 0.99) passes ν = (1, 1, 1)
    # (NIS 1.5) and stops ν = (10, 0, 0) (NIS 50).
    bank = KalmanBank(ConstantVelocity(1e-6))
    bank.add(np.zeros((3, 6)), np.broadcast_to(np.eye(6), (3, 6, 6)).copy(), np.array([0, 0, 5.0]))
    z = np.array([[1.0, 1, 1], [10, 0, 0], [0, 0, 0]])
    R = np.broadcast_to(np.eye(3), (3, 3, 3)).copy()
    acc, gated = bank.update_gated(np.arange(3), np.array([1e-3, 1e-3, 1.0]), z, R, H_POSITION,
                                   chi2.ppf(0.99, 3))
    assert acc.tolist() == [True, False, False] and gated.tolist() == [False, True, False]
    assert bank.rejected == 1
    assert np.allclose(bank.x[1], 0) and bank.x[0, 0] > 0.4


def _fp9(x0, P0):
    kf = KalmanFilter(dim_x=9, dim_z=3)
    kf.x, kf.P = x0.copy(), P0.copy()
    return kf


def _fp9_predict(kf, dt, sigma_a, tau, bvar):
    # independent oracle: the augmented F and Q written out in full
    F = np.eye(9)
    F[:3, 3:6] = dt * np.eye(3)
    a = np.exp(-dt / tau)
    F[6:, 6:] = a * np.eye(3)
    Q = np.zeros((9, 9))
    Q[:6, :6] = Q_discrete_white_noise(dim=2, dt=dt, var=sigma_a**2, block_size=3,
                                       order_by_dim=False)
    Q[6:, 6:] = np.diag((1 - a**2) * bvar)
    kf.predict(F=F, Q=Q)


def test_repeated_rows_and_bias_state_match_sequential_filterpy():
    """update_gated with a row repeated (two beacons of one D-ID in one step, given out of time
    order) must equal filterpy fusing them one after the other in time order; the bias-augmented
    model (z = p + b + w for beacons, z = p + v for VD) against filterpy with F, Q in full."""
    rng = np.random.default_rng(11)
    sa, tau = 1.5, 120.0
    bank = KalmanBank(ConstantVelocity(sa), bias=GaussMarkovBias(tau))
    n = 4
    bvar = np.tile([4.0, 4.0, 9.0], (n, 1))
    x0 = rng.normal(0, 5, (n, 6))
    P0 = np.broadcast_to(np.diag([4.0, 4, 4, 9, 9, 9]), (n, 6, 6)).copy()
    bank.add(x0, P0, np.zeros(n), bvar)
    full_P0 = np.zeros((n, 9, 9))
    full_P0[:, :6, :6] = P0
    full_P0[:, 6:, 6:] = bvar[:, :, None] * np.eye(3)
    ref = [_fp9(np.r_[x0[k], np.zeros(3)], full_P0[k]) for k in range(n)]
    t_ref = np.zeros(n)
    idx = np.array([2, 0, 2, 1, 2])  # row 2 three times
    t = np.array([0.9, 0.5, 0.3, 0.6, 0.6])
    z = rng.normal(0, 5, (5, 3))
    R = np.broadcast_to(0.25 * np.eye(3), (5, 3, 3)).copy()
    acc, gated = bank.update_gated(idx, t, z, R, H_BEACON_POSITION, gate=1e9)
    assert acc.all() and not gated.any()
    for k in np.lexsort((np.arange(5), t)):
        r = idx[k]
        _fp9_predict(ref[r], t[k] - t_ref[r], sa, tau, bvar[r])
        ref[r].update(z[k], R=R[k], H=H_BEACON_POSITION)
        t_ref[r] = t[k]
    # then a VD update at t = 1 of every row
    zv = rng.normal(0, 5, (n, 3))
    bank.update(np.arange(n), np.ones(n), zv, np.broadcast_to(np.eye(3), (n, 3, 3)), H_VD_BIASED)
    for r in range(n):
        _fp9_predict(ref[r], 1.0 - t_ref[r], sa, tau, bvar[r])
        ref[r].update(zv[r], R=np.eye(3), H=H_VD_BIASED)
    np.testing.assert_allclose(bank.x, np.array([kf.x.ravel() for kf in ref]), atol=1e-9)
    np.testing.assert_allclose(bank.P, np.array([kf.P for kf in ref]), atol=1e-9)


def test_late_measurement_is_retrodicted_exactly_without_process_noise():
    # With Q = 0 (σ_a → 0, τ → ∞) retrodiction x(t_b) = F(−Δ) x(t) is exact, so fusing a late
    # measurement must give the in-order posterior (linear-Gaussian: order does not matter).
    z1, z2 = np.array([[1.0, 2.0, 3.0]]), np.array([[1.5, 2.0, 2.0]])
    R = np.eye(3)[None]
    banks = [KalmanBank(ConstantVelocity(1e-9), max_lag=0.5) for _ in range(2)]
    for b in banks:
        b.add(np.zeros((1, 6)), 10 * np.eye(6)[None], np.array([0.0]))
    banks[0].update(np.array([0]), np.array([0.7]), z1, R)
    banks[0].update(np.array([0]), np.array([1.0]), z2, R)
    banks[1].update(np.array([0]), np.array([1.0]), z2, R)
    assert banks[1].update(np.array([0]), np.array([0.7]), z1, R).all()  # 0.3 s late
    assert banks[1].late == 1 and banks[1].rejected == 0
    np.testing.assert_allclose(banks[1].x, banks[0].x, atol=1e-6)
    np.testing.assert_allclose(banks[1].P, banks[0].P, atol=1e-6)
    assert not banks[1].update(np.array([0]), np.array([0.2]), z1, R).any()  # beyond max_lag
    assert banks[1].rejected == 1


def test_update_validates_inputs_and_add_rejects_indefinite_covariances():
    bank = KalmanBank()
    bank.add(np.zeros((1, 6)), np.eye(6)[None], np.array([0.0]))
    z, R = np.zeros((1, 3)), np.eye(3)[None]
    with pytest.raises(InputError, match="z"):
        bank.update_gated(np.array([0]), np.array([1.0]), np.full((1, 3), np.nan), R,
                          H_POSITION, 10.0)
    with pytest.raises(InputError, match="H"):
        bank.update(np.array([0]), np.array([1.0]), z, R, np.eye(3))
    with pytest.raises(InputError, match="H"):
        bank.update(np.array([0]), np.array([1.0]), z, R, np.full((3, 6), np.nan))
    with pytest.raises(InputError, match="idx"):
        bank.update(np.array([3]), np.array([1.0]), z, R)
    with pytest.raises(InputError, match="gate"):
        bank.update_gated(np.array([0]), np.array([1.0]), z, R, H_POSITION, np.nan)
    indefinite = np.eye(6)
    indefinite[0, 1] = indefinite[1, 0] = 2.0  # diagonal positive, eigenvalue −1
    with pytest.raises(InputError, match="semi-definite"):
        bank.add(np.zeros((1, 6)), indefinite[None], np.array([0.0]))
    bank.add(np.zeros((1, 6)), np.zeros((1, 6, 6)), np.array([0.0]))  # singular PSD is fine


@pytest.mark.slow
def test_nees_with_a_gauss_markov_gnss_bias():
    """M runs of a CV target observed only by 1 Hz GNSS beacons whose error is a first-order
    Gauss–Markov bias (σ 2/2/3 m, τ = 100 s, drawn from its stationary law) plus white noise
    (0.5 m). The truth follows the filter's model, so for the bias-augmented bank the
    run-averaged NEES of (p, v) is χ²(6M)/M at every step: its mean over steps must lie in the
    two-sided 95 % interval of χ²(6M)/M. Fusing the same beacons as white with R = bias² +
    white² (the old mapper) is overconfident: its mean NEES lies above the interval."""
    rng = np.random.default_rng(5)
    M, steps, dt, sa, tau = 300, 300, 0.1, 0.5, 100.0
    bs, ws = np.array([2.0, 2.0, 3.0]), 0.5
    model = ConstantVelocity(sa)
    truth = np.hstack([rng.normal(0, 50, (M, 3)), rng.normal(0, 3, (M, 3))])
    b = rng.normal(0, 1, (M, 3)) * bs
    P0 = np.broadcast_to(np.diag([100.0] * 3 + [9.0] * 3), (M, 6, 6)).copy()
    x0 = truth + rng.normal(0, 1, (M, 6)) * np.sqrt(np.diag(P0[0]))
    aug = KalmanBank(model, bias=GaussMarkovBias(tau))
    aug.add(x0, P0, np.zeros(M), np.tile(bs**2, (M, 1)))
    white = KalmanBank(model)
    white.add(x0, P0, np.zeros(M))
    G = np.vstack([dt**2 / 2 * np.eye(3), dt * np.eye(3)])
    a = np.exp(-dt / tau)
    idx = np.arange(M)
    nees = {"aug": [], "white": []}
    for k in range(1, steps + 1):
        t = k * dt
        truth = truth @ model.transition(np.array([dt]))[0].T + rng.normal(0, sa, (M, 3)) @ G.T
        b = a * b + np.sqrt(1 - a**2) * rng.normal(0, 1, (M, 3)) * bs
        if k % 10 == 0:
            z = truth[:, :3] + b + rng.normal(0, ws, (M, 3))
            aug.update(idx, t, z, np.broadcast_to(ws**2 * np.eye(3), (M, 3, 3)),
                       H_BEACON_POSITION)
            white.update(idx, t, z, np.broadcast_to(np.diag(bs**2 + ws**2), (M, 3, 3)))
        aug.predict_to(idx, t)
        white.predict_to(idx, t)
        for name, bank in (("aug", aug), ("white", white)):
            e = bank.x[:, :6] - truth
            P = bank.P[:, :6, :6]
            nees[name].append(np.einsum("ni,nij,nj->n", e, np.linalg.inv(P), e).mean())
    lo, hi = chi2.ppf([0.025, 0.975], 6 * M) / M
    aug_mean, white_mean = np.mean(nees["aug"][50:]), np.mean(nees["white"][50:])
    assert lo < aug_mean < hi, (aug_mean, lo, hi)
    assert white_mean > hi, white_mean
