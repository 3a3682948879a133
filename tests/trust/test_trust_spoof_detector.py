"""The spoof detector (pipeline.spoofing): thresholds against their formulas, the visibility
model against hand geometry, the miss-run rule against Monte Carlo, and the mapper with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.pids import ADPID, ObserverState
from pipeline.spoofing import SensorFOV, SpoofConfig, SpoofDetector, VisibilityModel
from testbed.experiments.attacks import AttackConfig, run_trial

GNSS = np.diag([5.0, 5.0, 10.0])
OBS = ObserverState(0.0, np.zeros(3), heading=0.0)
C20, S20 = math.cos(math.radians(20)), math.sin(math.radians(20))
C15, S15 = math.cos(math.radians(15)), math.sin(math.radians(15))  # inside ±35° less 3σ/r


def test_misses_needed_follows_the_false_alarm_budget():
    # (1 − Pd)^N ≤ α = budget · epoch: Pd 0.95 → N = ⌈ln 1e-5 / ln 0.05⌉ = 4 < n_min 5 (0.5 s);
    # Pd 0.7 → ⌈ln 1e-5 / ln 0.3⌉ = 10.
    c = SpoofConfig()
    assert c.alpha == pytest.approx(1e-5) and c.n_min == 5
    assert c.misses_needed(0.95) == 5
    assert c.misses_needed(0.7) == 10
    assert 0.3**10 <= c.alpha < 0.3**9


def test_visibility_fov_range_union_and_occlusion():
    front = SensorFOV("front", 100.0, azimuth_half_width=math.radians(35), p_detect=0.9)
    rear = SensorFOV("radar", 30.0, p_detect=0.5)
    vis = VisibilityModel((front, rear), body_radius=0.6, margin_sigma=3.0)
    claims = np.array([[50.0, 0, 0],      # front only
                       [20.0 * C15, 20.0 * S15, 0],  # front and radar: 1 − 0.1·0.5
                       [-20.0, 0, 0],     # behind, radar only
                       [-50.0, 0, 0],     # behind, beyond the radar
                       [98.0, 0, 0],      # inside 100 m but not by 3σ = 3 m
                       [60.0 * C20, 60.0 * S20, 0]])  # behind a track at 30 m, same bearing
    sigma = np.ones(len(claims))
    # occluders: a track at 30 m on bearing 20° (0.2 m above the line), and the claimed
    # vehicles at 50 m and 20 m themselves (within 3σ of their claims: not occluders)
    occ = np.array([[30.0 * C20, 30.0 * S20, 0.2], [50.0, 0, 0], [20.0 * C15, 20.0 * S15, 0]])
    pd = vis(OBS, claims, sigma, occ)
    # The track at 30 m subtends asin(0.6/30) = 1.15°; the claim at 60 m lies 0.38° off it.
    # (bearing 20° is inside the front sensor's ±35°, so without it the claim had Pd 0.9)
    np.testing.assert_allclose(pd, [0.9, 0.95, 0.5, 0.0, 0.0, 0.0])
    # 2° off the occluder's bearing is visible again
    a2 = math.radians(22.0)
    c2 = np.array([[60.0 * math.cos(a2), 60.0 * math.sin(a2), 0.0]])
    assert vis(OBS, c2, np.ones(1), occ)[0] == pytest.approx(0.9)


def _beacon(d, t, p):
    return ADPID(d, t, np.asarray(p, float), GNSS, np.zeros(3), 0.01 * np.eye(3))


@pytest.mark.slow
def test_miss_run_rule_fires_at_the_rate_of_n_misses_in_a_row():
    # Oracle: with independent misses (prob q) the last N epochs are all misses with
    # probability q^N, so the rule fires on a share q^N of the epochs. Pd = 0.5, α = 0.13 → N = 3
    # (0.5³ = 0.125 ≤ 0.13 < 0.25), n_min = 1: expected share 0.125. 6000 epochs; the firing
    # indicator is correlated over ~N epochs, so its SE is ≈ √(N·p(1−p)/n) = 0.0074; ±4 SE.
    cfg = SpoofConfig(false_alarm_per_s=1.3, epoch_period=0.1, min_unconfirmed_time=0.1,
                      clear_after=0.0, clear_confirmations=1, liar_min_samples=10**6)
    vis = VisibilityModel((SensorFOV("all", 500.0, p_detect=0.5),))
    sd = SpoofDetector(vis, cfg)
    rng = np.random.default_rng(7)
    p = np.array([40.0, 10.0, 5.0])
    n = 6000
    for k in range(n):
        t = 0.1 * k
        seen = rng.uniform() < 0.5
        pts = p[None] if seen else np.zeros((0, 3))
        sd.on_epoch(t, ObserverState(t, np.zeros(3)), {"x": _beacon("x", t, p)}, 3.0, pts,
                    np.repeat(np.eye(3)[None], len(pts), 0), {}, np.zeros((0, 3)))
    share = sd.counters["unconfirmed"] / n
    assert share == pytest.approx(0.125, abs=4 * 0.0074)


def _feed(sd, t, claim, vd):
    pts = np.asarray(vd, float).reshape(-1, 3)
    sd.on_epoch(t, ObserverState(t, np.zeros(3)), {"x": _beacon("x", t, claim)}, 3.0, pts,
                np.repeat(np.eye(3)[None], len(pts), 0), {}, np.zeros((0, 3)))


def test_ghost_flag_stays_and_an_honest_flag_clears_after_confirmation():
    vis = VisibilityModel((SensorFOV("all", 200.0, p_detect=0.95),))
    ghost, honest = SpoofDetector(vis), SpoofDetector(vis)
    p = np.array([50.0, 0, 0])
    for k in range(100):  # 10 s: both unseen for 1 s, then only the honest one is confirmed
        t = 0.1 * k
        _feed(ghost, t, p, [])
        _feed(honest, t, p, [] if k < 10 else [p + 0.5])
        if k == 4:  # the 5th unconfirmed epoch: 0.05⁵ ≤ α = 1e-5 and n_min = 5 reached
            assert ghost.is_flagged("x") and honest.is_flagged("x")
        if k == 3:
            assert not ghost.is_flagged("x")
    assert ghost.is_flagged("x")
    assert not honest.is_flagged("x")
    # cleared once 3 s (clear_after) have passed since the last firing at t = 0.9 s
    cleared = [h for h in honest.history if h[3] == "cleared"]
    assert cleared and cleared[0][0] == pytest.approx(3.9, abs=1e-9)


def test_jump_rule_flags_two_senders_of_one_d_id_but_not_gnss_noise(rng):
    sd = SpoofDetector(VisibilityModel((SensorFOV("all", 100.0),)))
    L = np.linalg.cholesky(GNSS)
    v = np.array([8.0, -3.0, 1.0])
    for k in range(2000):  # 2000 honest beacons at 1 Hz: gate 1 − 1e-7 → expect 0 jumps
        p = v * k + L @ rng.normal(size=3)
        sd.on_beacons(float(k), [ADPID("h", float(k), p, GNSS, v, 0.09 * np.eye(3))])
    assert sd.counters["jump"] == 0
    # a second sender 40 m away, 0.5 s after the last beacon: σ(Δ) per horizontal axis (the
    # trapezoid rule) = √(2·5 + (¼·10·0.5²)² + ¼·0.5²·0.18) = 3.2 m, 40 m / 3.2 m = 12.4 >
    # √χ²₃(1 − 1e-7) = 5.95
    p = v * 1999.5 + np.array([40.0, 0, 0])
    sd.on_beacons(1999.5, [ADPID("h", 1999.5, p, GNSS, v, 0.09 * np.eye(3))])
    assert sd.is_flagged("h") and sd.flags["h"].rule == "jump"


def test_jump_rule_trapezoid_bound_holds_for_bang_bang_and_catches_a_thief_after_a_gap(rng):
    # honest worst case for the trapezoid rule: |a| = a_jump = 10 m/s² forward for half of each
    # 2 s gap and backward for the other half (velocity back to v at every beacon): the
    # displacement beyond ½(v_a + v_b)Δt is exactly a Δt²/4 = 10 m, the rule's 1σ allowance
    sd = SpoofDetector(VisibilityModel((SensorFOV("all", 100.0),)))
    w = np.diag([1.0, 1.0, 1.0])  # white GNSS noise only (tight: the bound must carry it)
    v = np.array([10.0, 0.0, 0.0])
    for k in range(300):
        p = (v * 2 * k + np.array([10.0 * k, 0, 0])) + rng.normal(size=3)
        sd.on_beacons(2.0 * k, [ADPID("h", 2.0 * k, p, w, v, 0.09 * np.eye(3))])
    assert sd.counters["jump"] == 0
    # a thief 50 m ahead flying the other way, first heard 1.9 s after the owner's last fix:
    # constant-velocity test σ_x = √(2 + (½·10·1.9²)² + 1.9²·0.09) = 18.1 m → (50/18.1)² = 7.6
    # < χ²₃(1 − 1e-7) = 35.4, missed; trapezoid: prediction p_a + ½(v_a + v_b)Δt = p_a, so
    # Δ_x = 19 + 50 = 69 m, σ_x = √(2 + (¼·10·1.9²)² + ¼·1.9²·0.18) = 9.1 m → 57 > 35.4
    a = ADPID("t", 0.0, np.zeros(3), w, v, 0.09 * np.eye(3))
    b = ADPID("t", 1.9, np.array([69.0, 0, 0]), w, -v, 0.09 * np.eye(3))
    sd.on_beacons(0.0, [a])
    sd.on_beacons(1.9, [b])
    assert sd.is_flagged("t") and sd.flags["t"].rule == "jump"


def test_bad_configuration_is_a_typed_error():
    with pytest.raises(InputError):
        SpoofConfig(false_alarm_per_s=0.0)
    with pytest.raises(InputError):
        SpoofConfig(liar_probability=1.0)
    with pytest.raises(InputError):
        SensorFOV("x", 10.0, min_range=20.0)
    with pytest.raises(InputError):
        SpoofDetector("not callable")


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["ghost", "thief"])
def test_mapper_flags_attackers_and_never_selects_them(scenario):
    # Short trials (attack from 3 s, 8 s long) of the attack study: detected within 1 s of the
    # first attack beacon; no EC to the attacked D-ID after detection; no honest flag.
    cfg = AttackConfig(scenario=scenario, start=3.0, duration=8.0)
    for seed in range(2):
        r = run_trial(cfg, seed)
        assert r["detected"] and r["time_to_detection"] <= 1.0
        assert r["ec_to_attacker_after"] == 0
        assert r["false_alarms"] == 0


@pytest.mark.slow
def test_undefended_mapper_sends_to_the_thief():
    # The same trials without the detector: the stolen D-ID receives ECs (what the detector
    # prevents); seeds 0–1 of the thief scenario, measured 92 and 100 messages over 15 s.
    r = run_trial(AttackConfig(scenario="thief", start=3.0, duration=8.0), 0)
    assert r["ec_to_attacker_undefended"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("k", [0.0, 3.0, 6.0])
def test_liar_rule_power_matches_the_noncentral_chi2(k):
    # Oracle: with a precise VD point (cov 0.01 m² I) the residual is offset + bias, the bias
    # ~ N(0, C) constant over the window (GNSS τ ≫ 3 s), so the mean residual's NIS is
    # noncentral χ²₃ with λ = k² and the rule (gate χ²₃(0.999) = 16.27) fires with probability
    # ncx2.sf(16.27, 3, k²): 0.001, 0.229, 0.985. A claim beyond the confirmation gate
    # (χ²₃(0.9999) = 21.1) is vetoed as a mapping instead and flagged by the unconfirmed rule
    # (no VD point confirms it; 12 epochs ≥ n_min), so any flag counts. 400 trials: binomial
    # SE ≤ 0.021; ±4 SE.
    from scipy.stats import chi2, ncx2

    rng = np.random.default_rng(int(10 * k) + 1)
    L = np.linalg.cholesky(GNSS)
    vis = VisibilityModel((SensorFOV("all", 500.0, p_detect=0.95),))
    n, fired = 400, 0
    for _ in range(n):
        sd = SpoofDetector(vis)
        u = rng.normal(size=3)
        claim_err = k * L @ (u / np.linalg.norm(u)) + L @ rng.normal(size=3)
        truth = np.array([40.0, 5.0, 3.0])
        for e in range(12):
            t = 0.1 * e
            b = ADPID("x", t, truth + claim_err, GNSS)
            sd.on_epoch(t, ObserverState(t, np.zeros(3)), {"x": b}, 3.0, truth[None],
                        0.01 * np.eye(3)[None], {"x": 0}, np.zeros((0, 3)))
        fired += bool(sd.history)
    p = ncx2.sf(chi2.ppf(0.999, 3), 3, k * k) if k else 0.001
    se = max(np.sqrt(p * (1 - p) / n), 1 / n)
    assert fired / n == pytest.approx(p, abs=4 * se + 1e-9)


def test_jump_rule_with_the_gnss_split_and_stale_second_sender(rng):
    # Beacons carrying bias σ (2, 2, 3) m and white σ 1 m: between two fixes of one sender only
    # the white noise and the bias drift remain, σ(Δ) per axis = √(2·1 + 2·4·(1 − e^{−0.5/30})
    # + (½·10·0.5²)² + …) ≈ 1.8 m; a second sender 14 m away (7.8 σ > 5.95) is caught, while
    # without the split (C = bias² + white²: σ(Δ) ≈ 3.4 m, 4.1 σ) it is not.
    bias_s, white_s = np.array([2.0, 2.0, 3.0]), np.ones(3)
    C = np.diag(bias_s**2 + white_s**2)
    v = np.array([5.0, 0.0, 0.0])

    def beacon(t, p, split):
        kw = {"bias_sigma": bias_s, "white_sigma": white_s} if split else {}
        return ADPID("h", t, p, C, v, 0.09 * np.eye(3), **kw)

    for split, caught in ((True, True), (False, False)):
        sd = SpoofDetector(VisibilityModel((SensorFOV("all", 100.0),)))
        bias = bias_s * rng.normal(size=3)
        for k in range(300):  # 300 honest beacons, a common bias: no jump either way
            p = v * k + bias + white_s * rng.normal(size=3)
            sd.on_beacons(float(k), [beacon(float(k), p, split)])
        assert sd.counters["jump"] == 0
        p = v * 299.5 + bias + np.array([0.0, 14.0, 0.0])
        sd.on_beacons(299.5, [beacon(299.5, p, split)])
        assert sd.is_flagged("h") == caught
    # a stale beacon (older than the newest held) far from its back-prediction also counts
    sd = SpoofDetector(VisibilityModel((SensorFOV("all", 100.0),)))
    sd.on_beacons(10.0, [beacon(10.0, v * 10, True)])
    sd.on_beacons(10.1, [beacon(9.95, v * 9.95 + np.array([30.0, 0, 0]), True)])
    assert sd.is_flagged("h")


@pytest.mark.parametrize("velocity", [None, np.zeros(3)])
def test_a_fix_from_another_flight_is_not_jump_tested(velocity):
    """Two fixes of one D-ID 5e76 s apart (found by the mapper fuzz test): ½·a·Δt² alone
    overflows float64, so the jump rule must not be applied; the newer fix stays the held one and
    nothing is flagged."""
    sd = SpoofDetector(VisibilityModel((SensorFOV("all", 100.0),)))
    cov = np.diag([5.0, 5.0, 10.0])
    vcov = None if velocity is None else 0.01 * np.eye(3)
    now = ADPID("10.0.0.1", 2.6, np.array([10.0, 20.0, 50.0]), cov, velocity, vcov)
    ancient = ADPID("10.0.0.1", -5.1783796558272163e76, np.array([10.0, 20.0, 50.0]), cov,
                    velocity, vcov)
    sd.on_beacons(2.6, [now])
    sd.on_beacons(2.6, [ancient])
    assert not sd.is_flagged("10.0.0.1")
    assert not sd.flagged
