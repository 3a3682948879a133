"""The VD range-error state (a Gauss–Markov shaping filter): its prediction against the brute-force
F P Fᵀ + Q, and a Monte Carlo of correlated range errors against the covariance it claims."""

import numpy as np
from scipy.stats import chi2

from pipeline.imm import IMMModes
from pipeline.kalman import (
    H_POSITION,
    ConstantVelocity,
    CorrelatedRangeError,
    GaussMarkovBias,
    KalmanBank,
    predict,
)


def _spd(rng, n, k):
    A = rng.normal(size=(k, n, n))
    return A @ np.swapaxes(A, 1, 2) + n * np.eye(n)


def test_coloured_prediction_is_f_p_ft_plus_q():
    rng = np.random.default_rng(4)
    k, n = 5, 10
    dt = rng.uniform(0.01, 2.0, k)
    x, P = rng.normal(size=(k, n)), _spd(rng, n, k)
    cv, bg, col = ConstantVelocity(1.7), GaussMarkovBias(30.0), CorrelatedRangeError(0.4)
    bias_var, colour_var = rng.uniform(0.5, 4, (k, 3)), rng.uniform(0.001, 0.02, k)
    xp, Pp = predict(x, P, dt, cv, bg, bias_var, None, col, colour_var)
    for i in range(k):
        F = np.eye(n)
        F[:3, 3:6] = dt[i] * np.eye(3)
        ab, ac = np.exp(-dt[i] / 30.0), np.exp(-dt[i] / 0.4)
        F[6:9, 6:9] *= ab
        F[9, 9] = ac
        Q = np.zeros((n, n))
        Q[:6, :6] = cv.noise(dt[i:i + 1])[0]
        Q[6:9, 6:9] = np.diag((1 - ab**2) * bias_var[i])
        Q[9, 9] = (1 - ac**2) * colour_var[i]
        np.testing.assert_allclose(xp[i], F @ x[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Pp[i], F @ P[i] @ F.T + Q, rtol=1e-11, atol=1e-11)


def _monte_carlo(coloured: bool, runs: int = 400, seed: int = 9, consider: bool = False):
    """A target about 10 m away drifting at a velocity drawn from the filter's prior (N(0,
    0.1² m²/s²) per axis), seen at 30 Hz for 6 s: each point's range carries a Gauss–Markov log
    error (τ = 0.4 s, σ_c = 3 %) and white noise (1 %) along the line of sight, plus a little
    white angle noise. Returns the position NEES (runs,) at the end against the truth."""
    rng = np.random.default_rng(seed)
    dt, steps, tau, sc, sw = 1 / 30, 180, 0.4, 0.03, 0.01
    p0, v = np.array([8.0, 6.0, 0.0]), rng.normal(0, 0.1, (runs, 3))
    a = np.exp(-dt / tau)
    bank = KalmanBank(ConstantVelocity(1e-3),
                      colour=CorrelatedRangeError(tau, consider_range=consider)
                      if coloured else None)

    def measure(p, c):
        r = np.linalg.norm(p, axis=1)
        u = p / r[:, None]
        Rw = (r * sw)[:, None, None] ** 2 * u[:, :, None] * u[:, None, :] + 1e-4 * np.eye(3)
        Rc = (r * sc)[:, None, None] ** 2 * u[:, :, None] * u[:, None, :]
        w = np.einsum("nij,nj->ni", np.linalg.cholesky(Rw), rng.normal(size=(runs, 3)))
        return p + p * c[:, None] + w, Rw, Rc

    c = rng.normal(0, sc, runs)
    z, Rw, Rc = measure(np.tile(p0, (runs, 1)), c)
    P0 = np.zeros((runs, 6, 6))
    P0[:, :3, :3] = Rw + Rc
    P0[:, 3:, 3:] = 0.01 * np.eye(3)
    x0 = np.hstack([z, np.zeros((runs, 3))])
    if coloured:  # p = z − p c: P_pc = −σ_c² z, as the mapper starts a track
        bank.add(x0, P0, np.zeros(runs), colour_var=np.full(runs, sc**2),
                 colour_cross=-sc**2 * z)
    else:
        bank.add(x0, P0, np.zeros(runs))
    for s in range(1, steps):
        c = a * c + np.sqrt(1 - a * a) * sc * rng.normal(size=runs)
        p = p0 + v * (s * dt)
        z, Rw, Rc = measure(p, c)
        if coloured:
            # ∂z/∂c at the prediction (the measured z would put c itself into H: a spurious
            # "observation" of c that makes the filter overconfident)
            H = np.repeat(np.hstack([H_POSITION, np.zeros((3, 1))])[None], runs, axis=0)
            H[:, :, -1] = bank.predicted(np.arange(runs), s * dt)[0][:, :3]
            bank.update(np.arange(runs), np.full(runs, s * dt), z, Rw, H)
        else:  # the correlated part folded into R as if white
            bank.update(np.arange(runs), np.full(runs, s * dt), z, Rw + Rc)
    err = bank.x[:, :3] - p
    return np.einsum("ni,nij,nj->n", err, np.linalg.inv(bank.P[:, :3, :3]), err)


def test_correlated_range_error_state_is_consistent_by_monte_carlo_and_white_is_not():
    nees = _monte_carlo(True)
    runs = nees.size
    # consistent: runs·mean ~ χ²(3·runs) (independent runs); two-sided 99 % interval
    lo, hi = chi2.ppf([0.005, 0.995], 3 * runs) / runs
    assert lo <= nees.mean() <= hi, nees.mean()
    # the same errors taken as white: 180 frames averaged as independent, P ≈ 1/40 of the truth
    white = _monte_carlo(False)
    assert white.mean() > 5 * hi, white.mean()


def test_mapper_with_the_range_error_state_keeps_the_correlated_range_in_its_covariance():
    """The mapper with ``vd_error_tau``: 150 frames of one hovering target whose VD points
    declare a 3 % correlated range error keep that error in the track's range variance; folded
    as white (the default) the variance shrinks as if the frames were independent (the Monte
    Carlo above: a ≈ 6× gap in NEES)."""
    from pipeline.mapper import DPIMapper, MapperConfig
    from pipeline.pids import VDPID, ObserverState, PolarMeasurement

    def los_var(cfg):
        m = DPIMapper(cfg)
        for k in range(150):
            t = k / 30
            pm = PolarMeasurement(10.0, 0.4, 0.1, 0.1, 1e-3, 1e-3, range_bias_sigma=0.03)
            tr = m.step(t, ObserverState(t, np.zeros(3)), [VDPID(t=t, polar=pm)])
        u = tr[0].position / np.linalg.norm(tr[0].position)
        return float(u @ tr[0].P[:3, :3] @ u)

    coloured = los_var(MapperConfig(vd_error_tau=0.4, range_scale_tau=None))
    white = los_var(MapperConfig(range_scale_tau=None))
    assert coloured > 3 * white, (coloured, white)


def test_three_error_states_prediction_is_f_p_ft_plus_q():
    """Range and two cross-angle states (two correlation times): brute-force F P Fᵀ + Q."""
    rng = np.random.default_rng(5)
    k, n = 4, 9
    dt = np.r_[0.0, rng.uniform(0.01, 2.0, k - 1)]
    x, P = rng.normal(size=(k, n)), _spd(rng, n, k)
    cv, col = ConstantVelocity(0.8), CorrelatedRangeError(0.4, 30.0)
    colour_var = rng.uniform(1e-5, 0.02, (k, 3))
    xp, Pp = predict(x, P, dt, cv, None, None, None, col, colour_var)
    for i in range(k):
        F = np.eye(n)
        F[:3, 3:6] = dt[i] * np.eye(3)
        a = np.exp(-dt[i] / np.array([0.4, 30.0, 30.0]))
        F[6:, 6:] = np.diag(a)
        Q = np.zeros((n, n))
        Q[:6, :6] = cv.noise(dt[i:i + 1])[0]
        Q[6:, 6:] = np.diag((1 - a**2) * colour_var[i])
        np.testing.assert_allclose(xp[i], F @ x[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Pp[i], F @ P[i] @ F.T + Q, rtol=1e-11, atol=1e-11)


def _polar_point(r, th, ph):
    return r * np.array([np.cos(ph) * np.cos(th), np.cos(ph) * np.sin(th), np.sin(ph)])


def test_error_jacobian_against_finite_differences_of_the_polar_point():
    """Columns of ``error_jacobian``: ∂y/∂c_r of ``y e^{c_r}``, and the displacement per radian
    of cross angle — an azimuth change δ/cos φ and an elevation change δ of the polar point —
    by central differences of the spherical → Cartesian map (independent of the module)."""
    from pipeline.kalman import error_jacobian

    rng = np.random.default_rng(6)
    r, th, ph = rng.uniform(2, 80, 20), rng.uniform(-np.pi, np.pi, 20), rng.uniform(-1.2, 1.2, 20)
    q = np.array([_polar_point(*a) for a in zip(r, th, ph, strict=True)])
    G = error_jacobian(q, 3)
    h = 1e-6
    for i in range(20):
        d_r = (_polar_point(r[i] * np.exp(h), th[i], ph[i])
               - _polar_point(r[i] * np.exp(-h), th[i], ph[i])) / (2 * h)
        d_a = (_polar_point(r[i], th[i] + h / np.cos(ph[i]), ph[i])
               - _polar_point(r[i], th[i] - h / np.cos(ph[i]), ph[i])) / (2 * h)
        d_e = (_polar_point(r[i], th[i], ph[i] + h)
               - _polar_point(r[i], th[i], ph[i] - h)) / (2 * h)
        np.testing.assert_allclose(G[i], np.c_[d_r, d_a, d_e], rtol=1e-6, atol=1e-6 * r[i])
    np.testing.assert_array_equal(error_jacobian(q, 1)[:, :, 0], q)


def _angle_monte_carlo(carried: bool, runs: int = 300, seed: int = 11):
    """A target 12 m away drifting at a velocity drawn from the filter's prior (N(0, 0.01² m²/s²)
    per axis), seen at 30 Hz for 5 s; its bearing carries a Gauss–Markov cross-angle error (τ =
    20 s, 5 mrad per axis: a camera's mounting calibration) and 1 mrad white noise, its range
    1 % white. The measurement model is linearised once at the start (the drift moves the line
    of sight by < 0.1 mrad). Returns the final position NEES (runs,) against the truth."""
    rng = np.random.default_rng(seed)
    dt, steps, tau, sa, sw = 1 / 30, 150, 20.0, 5e-3, 1e-3
    p0 = np.array([9.0, 7.0, 3.0])
    v = rng.normal(0, 0.01, (runs, 3))
    a = np.exp(-dt / tau)
    col = CorrelatedRangeError(0.4, tau) if carried else None
    bank = KalmanBank(ConstantVelocity(1e-3), colour=col)
    from pipeline.kalman import error_jacobian

    G = error_jacobian(p0[None], 3)[0]  # fixed geometry: the linearisation point
    Rw = G @ np.diag([0.01**2, sw**2, sw**2]) @ G.T
    Ra = G[:, 1:] @ (sa**2 * np.eye(2)) @ G[:, 1:].T
    c = rng.normal(0, sa, (runs, 2))

    def z_of(c, p):
        w = rng.multivariate_normal(np.zeros(3), Rw, runs)
        return p + c @ G[:, 1:].T + w

    z = z_of(c, p0)
    x0 = np.hstack([z, np.zeros((runs, 3))])
    P0 = np.zeros((runs, 6, 6))
    P0[:, :3, :3] = Rw + Ra
    P0[:, 3:, 3:] = 1e-4 * np.eye(3)
    if carried:
        cvar = np.tile([0.0, sa**2, sa**2], (runs, 1))
        bank.add(x0, P0, np.zeros(runs), colour_var=cvar,
                 colour_cross=np.tile(-G * cvar[0], (runs, 1, 1)))
    else:
        bank.add(x0, P0, np.zeros(runs))
    H = np.hstack([H_POSITION, G]) if carried else H_POSITION
    for s in range(1, steps):
        c = a * c + np.sqrt(1 - a * a) * sa * rng.normal(size=(runs, 2))
        p = p0 + v * (s * dt)
        bank.update(np.arange(runs), np.full(runs, s * dt), z_of(c, p), np.repeat(
            (Rw if carried else Rw + Ra)[None], runs, axis=0), H)
    err = bank.x[:, :3] - p
    return np.einsum("ni,nij,nj->n", err, np.linalg.inv(bank.P[:, :3, :3]), err)


def test_cross_angle_error_states_are_consistent_by_monte_carlo_and_white_is_not():
    """With the angle states the NEES is χ²₃ (99 % interval of the mean over independent
    runs); the same calibration error folded as white makes the filter ≈ 150 frames too sure
    across the line of sight."""
    nees = _angle_monte_carlo(True)
    lo, hi = chi2.ppf([0.005, 0.995], 3 * nees.size) / nees.size
    assert lo <= nees.mean() <= hi, nees.mean()
    assert _angle_monte_carlo(False).mean() > 5 * hi


def test_mapper_with_angle_error_states_keeps_the_calibration_error_across_the_line_of_sight():
    """150 frames of a hovering target whose VD points declare a 5 mrad correlated bearing
    error (``angle_bias_sigma``) beside 1 mrad white: with ``vd_angle_error_tau`` the track's
    cross-range variance stays near (r · 5 mrad)², folded as white it shrinks as if the frames
    were independent (the Monte Carlo above: a > 5× gap in NEES)."""
    import pytest

    from pipeline.errors import InputError
    from pipeline.mapper import DPIMapper, MapperConfig
    from pipeline.pids import VDPID, ObserverState, PolarMeasurement

    def variances(cfg):
        """(along, across) the line of sight: the final track's position variances."""
        m = DPIMapper(cfg)
        for k in range(150):
            t = k / 30
            pm = PolarMeasurement(10.0, 0.4, 0.1, 0.1, 1e-3, 1e-3, range_bias_sigma=0.03,
                                  angle_bias_sigma=(5e-3, 5e-3))
            tr = m.step(t, ObserverState(t, np.zeros(3)), [VDPID(t=t, polar=pm)])
        u = tr[0].position / np.linalg.norm(tr[0].position)
        e = np.cross([0.0, 0.0, 1.0], u)
        e /= np.linalg.norm(e)
        P = tr[0].P[:3, :3]
        return float(u @ P @ u), float(e @ P @ e)

    carried = variances(MapperConfig(vd_error_tau=0.4, vd_angle_error_tau=30.0,
                                     range_scale_tau=None))[1]
    white_along, white = variances(MapperConfig(range_scale_tau=None))
    assert carried > 0.5 * (10.0 * 5e-3) ** 2 > 3 * white, (carried, white)
    # the bearing's states alone: the same across, while the range error stays folded as in
    # the default — along the line of sight the variance stays of the folded order (the angle
    # states move it only through second-order coupling: measured 7.5 %), far below the
    # (r · 3 %)² a carried range state keeps
    along, across = variances(MapperConfig(vd_angle_error_tau=30.0, range_scale_tau=None))
    assert across > 0.5 * (10.0 * 5e-3) ** 2
    assert white_along / 1.25 < along < 1.25 * white_along < 0.2 * (10.0 * 0.03) ** 2
    with pytest.raises(InputError, match="vd_angle_error_tau"):
        MapperConfig(vd_angle_error_tau=-1.0)


def test_polar_measurement_refuses_a_bad_angle_bias_and_folds_a_good_one():
    import pytest

    from pipeline.errors import InputError
    from pipeline.pids import PolarMeasurement

    for bad in ((1e-3,), (-1e-3, 1e-3), (np.nan, 1e-3)):
        with pytest.raises(InputError, match="angle_bias_sigma"):
            PolarMeasurement(10.0, 0.0, 0.0, 0.1, 1e-3, 1e-3, angle_bias_sigma=bad)
    pm = PolarMeasurement(10.0, 0.0, 0.0, 0.1, 3e-3, 1e-3, angle_bias_sigma=(4e-3, 0.0))
    assert pm.total_sigma_theta == pytest.approx(5e-3) and pm.total_sigma_phi == 1e-3


def test_consider_update_is_the_schmidt_kalman_update():
    """With the range state considered, the update equals the textbook Schmidt–Kalman form
    (Simon 2006, §7.4), written out by blocks: K_x = (P_xx H_xᵀ + P_xc H_cᵀ) S⁻¹,
    P_xx ← P_xx − K_x S K_xᵀ, P_xc ← P_xc − K_x (H_x P_xc + H_c P_cc), P_cc and x_c unchanged."""
    from pipeline.kalman import update

    rng = np.random.default_rng(12)
    k, n = 6, 7
    x, P = rng.normal(size=(k, n)), _spd(rng, n, k)
    H = rng.normal(size=(k, 3, n))
    R = _spd(rng, 3, k)
    z = rng.normal(size=(k, 3))
    xu, Pu, _, S = update(x, P, z, R, H, np.array([6]))
    for i in range(k):
        Hx, Hc = H[i, :, :6], H[i, :, 6:]
        Pxx, Pxc, Pcc = P[i, :6, :6], P[i, :6, 6:], P[i, 6:, 6:]
        Si = Hx @ Pxx @ Hx.T + Hx @ Pxc @ Hc.T + Hc @ Pxc.T @ Hx.T + Hc @ Pcc @ Hc.T + R[i]
        Kx = (Pxx @ Hx.T + Pxc @ Hc.T) @ np.linalg.inv(Si)
        np.testing.assert_allclose(S[i], Si, rtol=1e-10)
        np.testing.assert_allclose(xu[i, :6], x[i, :6] + Kx @ (z[i] - H[i] @ x[i]), rtol=1e-9,
                                   atol=1e-9)
        assert xu[i, 6] == x[i, 6]
        np.testing.assert_allclose(Pu[i, :6, :6], Pxx - Kx @ Si @ Kx.T, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(Pu[i, :6, 6:], Pxc - Kx @ (Hx @ Pxc + Hc @ Pcc), rtol=1e-8,
                                   atol=1e-9)
        np.testing.assert_allclose(Pu[i, 6:, 6:], Pcc, rtol=1e-9, atol=1e-12)


def test_considered_range_error_is_consistent_by_monte_carlo():
    """The Monte Carlo above with the range error considered instead of estimated: suboptimal
    but consistent, the mean NEES inside its 99 % χ² interval (and far from the white fold)."""
    nees = _monte_carlo(True, consider=True)
    lo, hi = chi2.ppf([0.005, 0.995], 3 * nees.size) / nees.size
    assert lo <= nees.mean() <= hi, nees.mean()


def test_mapper_options_from_text():
    """``KEY=VALUE`` text (the replay's ``--mapper``) becomes typed MapperConfig fields, and
    the summary's overrides list exactly what differs from the defaults."""
    import pytest

    from pipeline.errors import InputError
    from pipeline.mapper_config import MapperConfig, mapper_config_from_text, mapper_overrides

    cfg = mapper_config_from_text(["vd_error_tau=0.4", "vd_angle_error_tau=10",
                                   "vd_error_consider=True", "range_scale_tau=none",
                                   "bim_covariance=full"])
    assert (cfg.vd_error_tau, cfg.vd_angle_error_tau, cfg.vd_error_consider,
            cfg.range_scale_tau, cfg.bim_covariance) == (0.4, 10.0, True, None, "full")
    assert mapper_overrides(cfg) == {"vd_error_tau": 0.4, "vd_angle_error_tau": 10.0,
                                     "vd_error_consider": True, "range_scale_tau": None,
                                     "bim_covariance": "full"}
    assert mapper_overrides(mapper_config_from_text([])) == {} and \
        mapper_config_from_text([]) == MapperConfig()
    for bad in ("imm=none", "vd_error_tau", "vd_error_tau=x", "bim_covariance=round",
                "vd_angle_error_covariance_only=true"):  # the last without the angle states
        with pytest.raises(InputError):
            mapper_config_from_text([bad])
    assert mapper_config_from_text(["vd_angle_error_tau=10",
                                    "vd_angle_error_covariance_only=true"]
                                   ).vd_angle_error_covariance_only is True
    # over another base (the replay's): its fields stay unless overridden, and the summary
    # lists what differs from that base
    base = MapperConfig(vd_error_tau=10.0)
    cfg = mapper_config_from_text(["sigma_a=3"], base)
    assert (cfg.vd_error_tau, cfg.sigma_a) == (10.0, 3.0)
    assert mapper_overrides(cfg, base) == {"sigma_a": 3.0}
    assert mapper_config_from_text(["vd_error_tau=none"], base).vd_error_tau is None


def test_each_track_predicts_its_error_state_with_its_own_correlation_time():
    """Rows whose points declared τ = 0.5 s, 3 s or ∞ (a constant) predict their error state
    with that τ, not the layout's default: against the brute-force F P Fᵀ + Q of each row's
    first-order Gauss–Markov state (a = e^{−Δt/τ}, q = (1 − a²)σ²; a = 1, q = 0 for ∞)."""
    rng = np.random.default_rng(12)
    taus = np.array([0.5, 3.0, np.inf])
    k, n = taus.size, 7
    bank = KalmanBank(ConstantVelocity(0.8), colour=CorrelatedRangeError(10.0))
    x, P = rng.normal(size=(k, n)), _spd(rng, n, k)
    var = rng.uniform(0.001, 0.02, k)
    bank.add(x, P, np.zeros(k), colour_var=var, colour_tau=taus[:, None])
    dt = 0.7
    bank.predict_to(np.arange(k), dt)
    for i in range(k):
        F = np.eye(n)
        F[:3, 3:6] = dt * np.eye(3)
        a = np.exp(-dt / taus[i])
        F[6, 6] = a
        Q = np.zeros((n, n))
        Q[:6, :6] = ConstantVelocity(0.8).noise(np.array([dt]))[0]
        Q[6, 6] = (1 - a * a) * var[i]
        np.testing.assert_allclose(bank.x[i], F @ x[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(bank.P[i], F @ P[i] @ F.T + Q, rtol=1e-11, atol=1e-11)
    # a late measurement is retrodicted with the row's τ too: Q over the lag for the ∞ row is 0
    H = np.hstack([np.eye(3), np.zeros((3, 4))])
    HF, Rl = bank._retrodicted(np.array([2]), np.array([0.2]), np.eye(3)[None], H[None])
    np.testing.assert_allclose(HF[0][:, 6], 0.0)
    np.testing.assert_allclose(Rl[0] - np.eye(3), (H @ _lag_q(0.2, 0.8, n) @ H.T), atol=1e-12)


def _lag_q(lag, sigma_a, n):
    """The CV process noise over ``lag`` mapped back by F(−lag) (what retrodiction adds to R)."""
    F = np.eye(n)
    F[:3, 3:6] = -lag * np.eye(3)
    Q = np.zeros((n, n))
    Q[:6, :6] = ConstantVelocity(sigma_a).noise(np.array([lag]))[0]
    return F @ Q @ F.T


def test_mapper_tracks_take_the_correlation_time_their_points_declare():
    """A point that declares ``range_bias_tau`` gives its track that τ (a born track and an
    updated one); a point without keeps ``vd_error_tau``."""
    from pipeline.mapper import DPIMapper, MapperConfig
    from pipeline.pids import VDPID, ObserverState, PolarMeasurement

    m = DPIMapper(MapperConfig(vd_error_tau=10.0, range_scale_tau=None))
    for k, tau in enumerate((None, 2.5, 2.5)):
        pm = PolarMeasurement(10.0, 0.4, 0.1, 0.1, 1e-3, 1e-3, range_bias_sigma=0.03,
                              range_bias_tau=tau)
        m.step(k / 30, ObserverState(k / 30, np.zeros(3)), [VDPID(t=k / 30, polar=pm)])
        assert m.bank.colour_tau[0, 0] == (10.0 if tau is None else tau)
    import pytest

    from pipeline.errors import InputError
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="range_bias_tau"):
            PolarMeasurement(10.0, 0.4, 0.1, 0.1, 1e-3, 1e-3, range_bias_tau=bad)


def test_imm_keeps_a_considered_range_error_at_its_prior():
    """The interacting multiple model honours a consider state as the single-model bank does
    (its mode-matched updates run through the same update): fed range-biased points, the
    estimated range error moves off 0 in every mode, the considered one stays at exactly 0,
    and its variance stays above the estimated state's (it learns nothing of its own)."""
    from pipeline.imm import IMMBank, IMMModes

    rng = np.random.default_rng(3)
    z_rel = np.array([8.0, 6.0, 0.0])  # 10 m away, the range read 5 % long
    H = np.concatenate([H_POSITION, (z_rel[:, None])], axis=1)
    out = {}
    for consider in (False, True):
        bank = IMMBank(IMMModes(), colour=CorrelatedRangeError(5.0, consider_range=consider))
        P0 = np.diag([4.0, 4.0, 4.0, 1.0, 1.0, 1.0])
        bank.add(np.zeros((1, 6)), P0[None], np.zeros(1), colour_var=np.array([0.05**2]))
        for k in range(1, 31):
            z = z_rel * 1.05 + rng.normal(0, 0.01, 3)
            bank.update(np.array([0]), np.array([k / 30]), z[None], 1e-4 * np.eye(3)[None],
                        H)
        out[consider] = bank.inner.x[:, 6], bank.inner.P[:, 6, 6]
    assert np.all(np.abs(out[False][0]) > 1e-3)
    assert np.all(out[True][0] == 0.0)
    assert np.all(out[True][1] > out[False][1])


def test_mapper_nis_with_carried_range_error_is_chi_square_by_monte_carlo():
    """A mapper that carries the range error as a state reports the NIS of its own update: a
    still target 10 m away seen at 30 Hz, each point's log range off by a Gauss–Markov error
    (τ = 1 s, σ_c = 5 %) plus white noise (1 %), as the points declare. The innovations of a
    right model are white with S as claimed, so the mean NIS over 100 runs × 40 frames (after
    5) lies in the χ²₃ 99 % interval of its count (the association's NIS, which folds the
    correlated error into R afresh every frame, reads 2.07 on these runs)."""
    import dataclasses

    from pipeline.mapper import DPIMapper, MapperConfig
    from pipeline.pids import VDPID, ObserverState, PolarMeasurement

    rng = np.random.default_rng(21)
    runs, frames, burn, dt, tau, sc, sw = 100, 40, 5, 1 / 30, 1.0, 0.05, 0.01
    th, ph, r = 0.4, 0.1, 10.0
    a = np.exp(-dt / tau)
    cfg = MapperConfig(vd_error_tau=tau, range_scale_tau=None, imm=None, sigma_a=1e-3)
    own = ObserverState(0.0, np.zeros(3), position_cov=1e-8 * np.eye(3))
    got = []
    for _ in range(runs):
        m = DPIMapper(cfg)
        c = rng.normal(0, sc)
        for k in range(frames):
            t = k * dt
            if k:
                c = a * c + rng.normal(0, sc * np.sqrt(1 - a * a))
            pm = PolarMeasurement(r * np.exp(c) + rng.normal(0, r * sw),
                                  th + rng.normal(0, 1e-3), ph + rng.normal(0, 1e-3),
                                  r * sw, 1e-3, 1e-3, range_bias_sigma=sc)
            tracks = m.step(t, dataclasses.replace(own, t=t), [VDPID(t=t, polar=pm)])
            assert len(tracks) == 1
            if k >= burn:
                got.append(tracks[0].nis)
    got = np.array(got)
    lo, hi = chi2.ppf([0.005, 0.995], 3 * got.size) / got.size
    assert lo < got.mean() < hi, (got.mean(), lo, hi)


def test_covariance_only_update_is_the_folded_gain_with_its_joseph_covariance():
    """With the angle states carried in the covariance only, the update is written out by
    blocks (k: the other states, f: the folded ones): K_k = P_kk H_kᵀ (H_k P_kk H_kᵀ + R +
    H_f P_ff H_fᵀ)⁻¹, K_f = 0, P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ, S = H P Hᵀ + R."""
    from pipeline.kalman import update

    rng = np.random.default_rng(21)
    k, n = 5, 9
    f = np.array([7, 8])
    x, P = rng.normal(size=(k, n)), _spd(rng, n, k)
    H, R, z = rng.normal(size=(k, 3, n)), _spd(rng, 3, k), rng.normal(size=(k, 3))
    xu, Pu, _, S = update(x, P, z, R, H, folded=f)
    kept = np.arange(7)
    for i in range(k):
        Hk, Hf = H[i][:, kept], H[i][:, f]
        Pkk, Pff = P[i][np.ix_(kept, kept)], P[i][np.ix_(f, f)]
        K = np.zeros((n, 3))
        K[kept] = Pkk @ Hk.T @ np.linalg.inv(Hk @ Pkk @ Hk.T + R[i] + Hf @ Pff @ Hf.T)
        IKH = np.eye(n) - K @ H[i]
        np.testing.assert_allclose(xu[i], x[i] + K @ (z[i] - H[i] @ x[i]), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(Pu[i], IKH @ P[i] @ IKH.T + K @ R[i] @ K.T, rtol=1e-8,
                                   atol=1e-9)
        np.testing.assert_allclose(S[i], H[i] @ P[i] @ H[i].T + R[i], rtol=1e-10)
        assert (xu[i, f] == x[i, f]).all()


def test_covariance_only_posterior_is_the_monte_carlo_error_covariance():
    """The covariance after a covariance-only update is that estimator's true error covariance:
    states and noise drawn from the prior (x ~ N(x̂, P), w ~ N(0, R)), each draw's estimate
    made with the same gain; the sample covariance of the errors over 200 000 draws matches P
    to 3 % of each diagonal entry (the sampling error of a variance is √(2/N) ≈ 0.3 %; the
    rest is the product of correlated entries' sampling errors)."""
    from pipeline.kalman import update

    rng = np.random.default_rng(22)
    n, draws = 9, 200_000
    P = _spd(rng, n, 1)[0] / n
    H = rng.normal(size=(1, 3, n))
    R = _spd(rng, 3, 1) / 3
    x_hat = rng.normal(size=(1, n))
    z0 = rng.normal(size=(1, 3))
    _, Pu, _, _ = update(x_hat, P[None], z0, R, H, folded=np.array([7, 8]))
    # the gain is linear: recover it from the update of unit innovations
    K = np.stack([update(x_hat, P[None], (H[0] @ x_hat[0] + e)[None], R, H,
                         folded=np.array([7, 8]))[0][0] - x_hat[0] for e in np.eye(3)], axis=1)
    x = x_hat[0] + rng.multivariate_normal(np.zeros(n), P, draws)
    z = x @ H[0].T + rng.multivariate_normal(np.zeros(3), R[0], draws)
    err = x_hat[0] + (z - H[0] @ x_hat[0]) @ K.T - x
    C = np.cov(err.T)
    np.testing.assert_allclose(np.diag(C), np.diag(Pu[0]), rtol=0.03)
    assert np.abs(C - Pu[0]).max() < 0.03 * np.diag(Pu[0]).max()


def _final_nees_with_bearing_states(runs: int = 30, frames: int = 90, **options):
    """Per run (independent), the last epoch's position NEES and position of a mapper
    (``options`` on the config below) tracking a target in
    constant velocity (drawn from N(0, 1 m²/s²) per axis, 30 m out) from an observer flying
    across the line of sight at 4 m/s, seen at 30 Hz for 3 s. Each run draws the camera's
    log-range scale (σ 0.116) and cross-angle offsets (σ 11.5 / 10.2 mrad) once, as a
    calibration does, and adds white noise (3 % range, 2 mrad angles); every VD point declares
    exactly that (``range_bias_sigma``, ``angle_bias_sigma``), and the mapper carries the
    range error as a state of τ = 1000 s (a constant over the flight)."""
    from pipeline.mapper import DPIMapper, MapperConfig
    from pipeline.pids import VDPID, ObserverState, PolarMeasurement

    cfg = MapperConfig(**{"imm": None, "sigma_a": 0.5, "range_scale_tau": None,
                          "vd_error_tau": 1000.0, **options})
    br_s, ba_s, be_s, sw, sa = 0.116, 0.0115, 0.0102, 0.03, 0.002
    out, where = [], []
    for run in range(runs):
        rng = np.random.default_rng(run)
        br, ba, be = rng.normal(0, br_s), rng.normal(0, ba_s), rng.normal(0, be_s)
        p0, v = np.array([30.0, 10.0, 5.0]), rng.normal(0, 1.0, 3)
        vo = np.array([0.0, 4.0, 0.0])
        m = DPIMapper(cfg)
        for k in range(frames):
            t = k / 30
            p, o = p0 + v * t, vo * t
            rel = p - o
            r = np.linalg.norm(rel)
            th, ph = np.arctan2(rel[1], rel[0]), np.arcsin(rel[2] / r)
            pm = PolarMeasurement(
                r * np.exp(br) + rng.normal(0, sw * r),
                th + ba / np.cos(ph) + rng.normal(0, sa / np.cos(ph)),
                ph + be + rng.normal(0, sa), sw * r, sa / np.cos(ph), sa,
                range_bias_sigma=br_s, angle_bias_sigma=(ba_s / np.cos(ph), be_s))
            tracks = m.step(t, ObserverState(t, o, vo, position_cov=np.eye(3) * 1e-6),
                            [VDPID(t=t, polar=pm)])
        (track,) = tracks
        d = track.position - p
        out.append(d @ np.linalg.solve(track.P[:3, :3], d))
        where.append(track.position)
    return np.array(out), np.array(where)


def test_bearing_states_in_the_covariance_only_keep_the_mapper_consistent_and_estimated_do_not():
    """The bearing offset is unobservable against the target's position across the line of
    sight except through the slow turn of the line of sight; estimated with a Jacobian taken at
    the track's own jittering prediction, the filter reads that jitter as information, and its
    covariance collapses. Carried in the covariance only, the mean last-epoch NEES over the
    independent runs lies inside the 99 % interval of χ²₃ averaged over them; estimated, it is
    more than twice the interval's top."""
    lo, hi = chi2.ppf([0.005, 0.995], 3 * 30) / 30
    bearing = {"vd_angle_error_tau": 1000.0}
    nees, _ = _final_nees_with_bearing_states(vd_angle_error_covariance_only=True, **bearing)
    assert lo <= nees.mean() <= hi, nees.mean()
    assert _final_nees_with_bearing_states(**bearing)[0].mean() > 2 * hi


def test_bearing_error_analysis_makes_the_white_filter_consistent_and_leaves_its_tracks():
    """The same case, tracked by the IMM, with the bearing's error folded into R as white (the
    default): the tracks' positions with the error analysis are the white filter's, bit for
    bit, and their
    reported covariance (the analysis's) gives a mean last-epoch NEES inside the 99 %
    interval of χ²₃ over the runs; the white filter's own P is more than 5× its top."""
    lo, hi = chi2.ppf([0.005, 0.995], 3 * 30) / 30
    imm = IMMModes()
    nees, where = _final_nees_with_bearing_states(
        imm=imm, vd_angle_error_tau=1000.0, vd_error_analysis=True)
    white, where_white = _final_nees_with_bearing_states(imm=imm)
    assert where.tobytes() == where_white.tobytes()
    assert lo <= nees.mean() <= hi, nees.mean()
    assert white.mean() > 5 * hi
