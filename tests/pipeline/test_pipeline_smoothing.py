"""RTS smoothing against filterpy's KalmanFilter.rts_smoother on the same filtered track."""

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from pipeline.smoothing import smooth_cv_track


def test_smoothed_cv_track_matches_filterpy_rts_smoother():
    rng = np.random.default_rng(5)
    dt, n, sa = 0.1, 60, 1.5
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.F = np.eye(6)
    kf.F[:3, 3:] = dt * np.eye(3)
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    kf.R = 0.25 * np.eye(3)
    kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=sa**2, block_size=3, order_by_dim=False)
    kf.x, kf.P = np.zeros(6), 10 * np.eye(6)
    truth, xs, Ps = np.zeros(6), [], []
    for _ in range(n):
        truth[3:] += rng.normal(0, sa * np.sqrt(dt), 3)
        truth[:3] += truth[3:] * dt
        kf.predict()
        kf.update(truth[:3] + rng.normal(0, 0.5, 3))
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
    xs, Ps = np.array(xs), np.array(Ps)
    ref_x, ref_P, _, _ = kf.rts_smoother(xs, Ps)
    x_s, P_s = smooth_cv_track(np.arange(n) * dt, xs, Ps, np.full(n, sa**2))
    np.testing.assert_allclose(x_s, ref_x, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(P_s, ref_P, rtol=1e-9, atol=1e-12)
    # smoothing never claims less certainty than filtering
    assert (np.trace(P_s, axis1=1, axis2=2) <= np.trace(Ps, axis1=1, axis2=2) + 1e-12).all()


def test_smoothed_track_with_gauss_markov_states_matches_filterpy_rts_smoother():
    """A CV track with a three-axis GNSS bias (τ 300 s) and a VD range error (τ 2 s) as extra
    states, filtered by filterpy with the same augmented F and Q: the smoother's rebuilt
    predictions give filterpy's RTS result on the whole state; one extra state of τ = ∞ (a
    random constant) too."""
    rng = np.random.default_rng(6)
    dt, n, sa = 0.1, 50, 1.2
    for taus, var in (((300.0, 300.0, 300.0, 2.0), (2.0, 2.0, 9.0, 0.01)),
                      ((np.inf,), (0.04,))):
        taus, var = np.array(taus), np.array(var)
        m = taus.size
        dim = 6 + m
        a = np.exp(-dt / taus)
        kf = KalmanFilter(dim_x=dim, dim_z=3)
        kf.F = np.eye(dim)
        kf.F[:3, 3:6] = dt * np.eye(3)
        kf.F[6:, 6:] = np.diag(a)
        kf.Q = np.zeros((dim, dim))
        kf.Q[:6, :6] = Q_discrete_white_noise(dim=2, dt=dt, var=sa**2, block_size=3,
                                              order_by_dim=False)
        kf.Q[6:, 6:] = np.diag((1 - a * a) * var)
        kf.H = np.hstack([np.eye(3), np.zeros((3, 3)), rng.normal(size=(3, m))])  # extras seen
        kf.R = 0.25 * np.eye(3)
        kf.x, kf.P = np.zeros(dim), np.diag([10.0] * 6 + list(var))
        xs, Ps = [], []
        for _ in range(n):
            kf.predict()
            kf.update(rng.normal(0, 1.0, 3))
            xs.append(kf.x.copy())
            Ps.append(kf.P.copy())
        xs, Ps = np.array(xs), np.array(Ps)
        ref_x, ref_P, _, _ = kf.rts_smoother(xs, Ps)
        x_s, P_s = smooth_cv_track(np.arange(n) * dt, xs, Ps, np.full(n, sa**2),
                                   np.tile(taus, (n, 1)), np.tile(var, (n, 1)))
        np.testing.assert_allclose(x_s, ref_x, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(P_s, ref_P, rtol=1e-8, atol=1e-11)
