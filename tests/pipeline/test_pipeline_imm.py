"""IMM bank: filterpy's IMMEstimator as the reference, the mode chain, the observer-following mode
against a brute-force relative-frame prediction, gating on the mixture."""

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import IMMEstimator, KalmanFilter

from pipeline.errors import InputError
from pipeline.imm import IMMBank, IMMModes
from pipeline.kalman import (
    H_BEACON_POSITION,
    H_POSITION,
    ConstantVelocity,
    GaussMarkovBias,
    pad_columns,
)

DT = 1 / 30


def _kf(x0, P0, sigma_a, R):
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.x, kf.P = x0.copy(), P0.copy()
    kf.F = np.eye(6)
    kf.F[:3, 3:] = DT * np.eye(3)
    kf.H = H_POSITION.copy()
    kf.R = R.copy()
    kf.Q = Q_discrete_white_noise(dim=2, dt=DT, var=sigma_a**2, block_size=3, order_by_dim=False)
    return kf


def test_imm_bank_matches_filterpy_imm_estimator_on_the_same_inputs():
    modes = IMMModes((0.5, 6.0), (5.0, 1.0))
    rng = np.random.default_rng(3)
    n, R = 3, np.diag([0.04, 0.09, 0.25])
    x0 = rng.normal(0, 3, (n, 6))
    P0 = np.broadcast_to(np.diag([1.0, 1, 1, 4, 4, 4]), (n, 6, 6)).copy()
    bank = IMMBank(modes)
    bank.add(x0, P0, np.zeros(n))
    M = modes.transition(DT)
    refs = [IMMEstimator([_kf(x0[k], P0[k], s, R) for s in modes.sigma_a],
                         modes.stationary(), M) for k in range(n)]
    truth = x0.copy()
    for step in range(1, 90):
        accel = np.where(30 <= step < 50, 4.0, 0.0)  # a manoeuvre in the middle
        truth[:, 3:] += accel * DT
        truth[:, :3] += truth[:, 3:] * DT
        z = truth[:, :3] + rng.multivariate_normal(np.zeros(3), R, n)
        bank.update(np.arange(n), np.full(n, step * DT), z, np.broadcast_to(R, (n, 3, 3)),
                    H_POSITION)
        for k, ref in enumerate(refs):
            ref.predict()
            ref.update(z[k])
            np.testing.assert_allclose(bank.x[k], ref.x, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(bank.P[k], ref.P, rtol=1e-8, atol=1e-11)
            np.testing.assert_allclose(bank.mu[k], ref.mu, rtol=1e-8, atol=1e-12)
    # the manoeuvre mode took over during the manoeuvre: the filter saw it
    assert bank.mu[:, 1].max() > 0 and np.isclose(bank.mu.sum(axis=1), 1).all()


def test_manoeuvre_mode_probability_rises_in_a_manoeuvre_and_falls_in_cruise():
    modes = IMMModes()
    rng = np.random.default_rng(8)
    bank = IMMBank(modes)
    bank.add(np.zeros((1, 6)), np.diag([0.1, 0.1, 0.1, 1, 1, 1])[None], np.zeros(1))
    x, v, R = np.zeros(3), np.zeros(3), 0.01 * np.eye(3)
    mu_man = []
    for step in range(1, 301):  # 10 s: cruise, a 4 m/s² manoeuvre over 4–5 s, cruise
        a = np.array([4.0, 0, 0]) if 120 <= step < 150 else np.zeros(3)
        v = v + a * DT
        x = x + v * DT
        z = x + rng.normal(0, 0.1, 3)
        bank.update(np.array([0]), np.array([step * DT]), z[None], R[None], H_POSITION)
        mu_man.append(bank.mu[0, 1])
    mu_man = np.array(mu_man)
    assert mu_man[125:150].mean() > 0.5  # in the manoeuvre the manoeuvre mode dominates
    assert mu_man[60:119].mean() < 0.3 and mu_man[220:].mean() < 0.3  # cruise


def test_transition_is_a_continuous_time_chain():
    modes = IMMModes((0.5, 6.0), (5.0, 1.0))
    P1, P2 = modes.transition(0.3), modes.transition(0.7)
    np.testing.assert_allclose(P1 @ P2, modes.transition(1.0), rtol=1e-12)
    np.testing.assert_allclose(modes.transition(0.0), np.eye(2))
    # two modes, closed form: p(0→1) = λ01/(λ01+λ10) (1 − e^{−(λ01+λ10)Δ})
    l01, l10, d = 1 / 5.0, 1 / 1.0, 0.4
    p01 = l01 / (l01 + l10) * (1 - np.exp(-(l01 + l10) * d))
    assert modes.transition(d)[0, 1] == pytest.approx(p01, rel=1e-12)
    np.testing.assert_allclose(modes.stationary() @ modes.transition(d), modes.stationary())
    # the bank's batched eigendecomposition form against scipy's expm, three modes too
    for m in (modes, IMMModes((0.5, 2.0, 6.0), (5.0, 3.0, 1.0))):
        dts = np.array([0.0, 1 / 30, 0.37, 2.5, 40.0])
        batched = IMMBank(m).transition(dts)
        for k, dt in enumerate(dts):
            np.testing.assert_allclose(batched[k], m.transition(dt), rtol=1e-10, atol=1e-13)


def test_observer_following_mode_is_cv_in_the_observer_frame():
    """A following mode predicts what a CV model of the relative state does, with the observer's
    own motion (constant acceleration over the interval) added back: brute force by hand."""
    modes = IMMModes((0.5, 0.5), (5.0, 5.0), (True, True))
    bank = IMMBank(modes)
    x0 = np.array([10.0, -3.0, 4.0, 1.0, 0.5, -0.2])
    bank.add(x0[None], np.eye(6)[None], np.zeros(1))
    po, vo, ao = np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.0, 0.2]), np.array([2.0, -1.0, 0.5])
    bank.observe_own(0.0, vo)
    dt = 0.4
    bank.observe_own(dt, vo + ao * dt)
    xp, _ = bank.predicted(np.array([0]), dt)
    r, w = x0[:3] - po, x0[3:] - vo  # the relative state
    r1, w1 = r + w * dt, w  # CV in the observer's frame
    po1, vo1 = po + vo * dt + ao * dt**2 / 2, vo + ao * dt
    np.testing.assert_allclose(xp[0], np.r_[r1 + po1, w1 + vo1], atol=1e-12)


def test_gate_on_the_mixture_rejects_an_outlier_for_every_mode():
    bank = IMMBank()
    bank.add(np.zeros((2, 6)), np.broadcast_to(0.1 * np.eye(6), (2, 6, 6)), np.zeros(2))
    z = np.array([[0.1, 0.0, 0.0], [50.0, 0.0, 0.0]])
    R = np.broadcast_to(0.01 * np.eye(3), (2, 3, 3))
    x_before = bank.inner.x.copy()
    acc, gated = bank.update_gated(np.arange(2), np.full(2, 0.1), z, R, H_POSITION, gate=16.0)
    assert acc.tolist() == [True, False] and gated.tolist() == [False, True]
    np.testing.assert_array_equal(bank.inner.x[2:], x_before[2:])  # both modes of row 1 kept


def test_bad_modes_are_refused():
    with pytest.raises(InputError, match="same length"):
        IMMModes((1.0,), (1.0,))
    with pytest.raises(InputError, match="one flag per mode"):
        IMMModes((1.0, 2.0), (1.0, 1.0), (True,))
    with pytest.raises(InputError, match="sojourn"):
        IMMModes((1.0, 2.0), (1.0, -1.0))


def _einsum_mixed(bank, i, dt):
    """The mixing step by its einsum formulas (module docstring), the reference of the
    compiled kernel."""
    m = bank.modes.m
    mu, pi = bank.mu[i], bank.transition(dt)
    c = np.einsum("ki,kij->kj", mu, pi)
    w = pi * mu[:, :, None] / np.maximum(c, 1e-300)[:, None, :]
    rows = (i[:, None] * m + np.arange(m)).ravel()
    x = bank.inner.x[rows].reshape(i.size, m, -1)
    P = bank.inner.P[rows].reshape(i.size, m, *bank.inner.P.shape[1:])
    x0 = np.einsum("kij,kia->kja", w, x)
    d = x[:, :, None, :] - x0[:, None, :, :]
    P0 = np.einsum("kij,kijab->kjab", w, P[:, :, None] + d[..., :, None] * d[..., None, :])
    return c, x0.reshape(-1, x.shape[-1]), P0.reshape(-1, *P.shape[-2:])


def _random_bank(rng, modes, n, bias=None):
    bank = IMMBank(modes, bias=bias, max_lag=1.0)
    k = 6 if bias is None else 9
    A = rng.standard_normal((n * modes.m, k, k))
    bank.add(rng.normal(0, 50, (n, 6)), np.broadcast_to(np.eye(6), (n, 6, 6)), np.zeros(n),
             **({} if bias is None else {"bias_var": rng.uniform(1, 9, (n, 3))}))
    bank.inner.x = bank.inner.x + rng.normal(0, 3, bank.inner.x.shape)
    bank.inner.P = A @ A.transpose(0, 2, 1) + np.eye(k)
    bank.mu = rng.dirichlet(np.ones(modes.m), n)
    return bank


@pytest.mark.parametrize("modes", [IMMModes(), IMMModes((0.5, 2.0, 6.0), (5.0, 3.0, 1.0))],
                         ids=["two", "three"])
def test_compiled_mixing_and_mixture_give_the_einsum_formulas_bits(modes):
    """Exact equality, not a tolerance: the kernels do the formulas' products and sums in the
    same order, so the tracker's outputs do not move when the kernels replace the einsums."""
    from pipeline.imm import _mixture

    rng = np.random.default_rng(5)
    bank = _random_bank(rng, modes, 40, GaussMarkovBias(300.0))
    bank.mu[3] = np.r_[1.0, np.full(modes.m - 1, 1e-10)]  # a mode at the probability floor
    i = rng.permutation(40)[:25].astype(np.intp)
    dt = rng.choice([0.0, 1 / 30, 0.1, 1.7], i.size)
    for got, want in zip(bank._mixed(i, dt), _einsum_mixed(bank, i, dt), strict=True):
        assert got.tobytes() == want.tobytes()
    m = modes.m
    x, P = bank.inner.x.reshape(40, m, -1), bank.inner.P.reshape(40, m, 9, 9)
    xm = np.einsum("nj,nji->ni", bank.mu, x)
    d = x - xm[:, None, :]
    Pm = np.einsum("nj,njab->nab", bank.mu, P + d[..., :, None] * d[..., None, :])
    got_x, got_P = _mixture(bank.mu, bank.inner.x, bank.inner.P)
    assert got_x.tobytes() == xm.tobytes() and got_P.tobytes() == Pm.tobytes()


@pytest.mark.parametrize("bias", [None, GaussMarkovBias(300.0)], ids=["cv", "bias"])
def test_compiled_cycle_gives_the_numpy_cycle_bits(bias, monkeypatch):
    """The compiled CV prediction (predicted, predict_to and the updates) against the numpy one
    (:func:`pipeline.kalman.predict` through the inner bank), bit for bit, over gated, late and
    dropped measurements."""
    import pipeline.imm as imm

    assert imm._compiled_predict_agrees(ConstantVelocity(0.5), bias)  # else it never runs
    rng = np.random.default_rng(9)
    fast = _random_bank(rng, IMMModes(), 12, bias)
    slow = _random_bank(np.random.default_rng(9), IMMModes(), 12, bias)
    H = pad_columns(H_BEACON_POSITION if bias else H_POSITION, fast.dim)
    R = np.broadcast_to(np.eye(3), (16, 3, 3))
    for step in range(1, 15):
        t = 0.1 * step
        idx = rng.integers(0, 12, 16)  # repeated rows: fused in rounds
        tb = t - rng.uniform(0, 1.3, 16) * (rng.random(16) < 0.3)  # late, some beyond max_lag
        z = fast.x[idx, :3] + rng.normal(0, 1, (16, 3)) * rng.choice([1.0, 40.0], (16, 1))
        out = []
        for bank, compiled in ((fast, True), (slow, False)):
            with monkeypatch.context() as mp:
                if not compiled:
                    mp.setattr(imm, "_compiled_predict_agrees", lambda *a: False)
                xp, Pp = bank.predicted(np.arange(12), t)
                acc, gated = bank.update_gated(idx, tb, z, R, H, 16.27, check=False)
                bank.update(np.arange(6), np.full(6, t), z[:6], R[:6], H, check=False)
                bank.predict_to(np.arange(12), t + 0.05)
            out.append((xp, Pp, acc, gated, bank.inner.x, bank.inner.P, bank.inner.t, bank.mu))
        for a, b in zip(*out, strict=True):
            assert a.tobytes() == b.tobytes()
        assert (fast.late, fast.rejected) == (slow.late, slow.rejected)
    assert fast.late and fast.rejected and out[0][3].any()  # every branch was taken
