"""EC decision logic (pipeline.ec): the intended-receiver rule against the mapper's own
predicates (an independent implementation of the same geometry), and the RI/RU/NI counts against
brute-force per-(message, receiver) counting."""

import numpy as np
import pytest

from pipeline.ec import (
    ECCounts,
    IntendedRule,
    disturbance_rate,
    feedback_reply_window_s,
    hit_rate,
    intended_mask,
    intended_probability,
    intended_receivers,
)
from pipeline.errors import InputError
from pipeline.mapper import Track, all_of, approaching, behind, within
from pipeline.pids import ObserverState


def test_intended_mask_matches_mapper_predicates():
    # Oracle: DPIMapper.select's predicates evaluated one track at a time on the same states.
    rng = np.random.default_rng(1)
    rule = IntendedRule(radius_m=60.0, half_angle_rad=np.pi / 2)
    pred = all_of(behind(rule.half_angle_rad), approaching(), within(rule.radius_m))
    for _ in range(20):
        ps, vs = rng.uniform(0, 100, 3), rng.normal(0, 10, 3)
        p, v = ps + rng.uniform(-90, 90, (200, 3)), rng.normal(0, 15, (200, 3))
        obs = ObserverState(0.0, ps, vs, float(np.arctan2(vs[1], vs[0])))
        want = [pred(Track(0, "x", 0.0, np.r_[p[k], v[k]], np.eye(6), np.nan, None, 1), obs)
                for k in range(200)]
        got = intended_mask(ps, vs, p, v, rule)
        assert got.tolist() == want
        assert 0 < got.sum() < 200  # the draw exercises both outcomes


def test_intended_receivers_geometry():
    # Sender at the origin flying east at 10 m/s. 1: 30 m behind, faster (approaching) → intended.
    # 2: ahead. 3: behind but slower (receding). 4: behind, approaching, 100 m away (> radius).
    p = np.array([[0, 0, 0], [-30, 0, 0], [30, 0, 0], [-30, 5, 0], [-100, 0, 0]], float)
    v = np.array([[10, 0, 0], [15, 0, 0], [15, 0, 0], [5, 0, 0], [20, 0, 0]], float)
    assert intended_receivers(0, p, v, IntendedRule(50.0)).tolist() == [1]
    assert intended_receivers(0, p, v, IntendedRule(150.0)).tolist() == [1, 4]
    with pytest.raises(InputError):
        intended_receivers(7, p, v, IntendedRule())
    # Given distances (e.g. RSSI ranges) replace the geometric ones in the "within" test only.
    far = np.array([0, 80, 0, 0, 40.0])
    assert intended_mask(p[0], v[0], p, v, IntendedRule(50.0), far).tolist() == \
        [False, False, False, False, True]


def test_counts_match_brute_force():
    rng = np.random.default_rng(2)
    c = ECCounts()
    ri = ru = ni = 0
    lat = []
    for _ in range(300):
        want = set(rng.choice(30, rng.integers(0, 5), replace=False).tolist())
        got = {int(j): 1.0 + rng.random() for j in rng.choice(30, rng.integers(0, 8),
                                                               replace=False)}
        c.add(sorted(want), got, 1.0)
        for j in range(30):  # per (message, receiver)
            ri += j in want and j in got
            ru += j not in want and j in got
            ni += j in want and j not in got
            if j in want and j in got:
                lat.append(got[j] - 1.0)
    assert (c.ri, c.ru, c.ni, c.messages) == (ri, ru, ni, 300)
    assert sorted(c.latencies_s) == pytest.approx(sorted(lat))
    assert c.hit_rate == ri / (ri + ni)
    assert c.disturbance_rate == ru / (ru + ri)
    assert np.isnan(hit_rate(0, 0)) and np.isnan(disturbance_rate(0, 0))


def test_feedback_window_and_rule_errors():
    assert feedback_reply_window_s(10, 4e-4) == pytest.approx(4e-3)
    assert feedback_reply_window_s(0, 4e-4) == 0.0
    with pytest.raises(InputError):
        feedback_reply_window_s(-1, 4e-4)
    with pytest.raises(InputError):
        IntendedRule(radius_m=0.0)
    with pytest.raises(InputError):
        IntendedRule(half_angle_rad=4.0)


# -- intended_probability (probabilistic selection of receivers from tracks) ----------------
_RULE = IntendedRule()
_PS, _VS = np.zeros(3), np.array([10.0, 0.0, 0.0])  # sender at the origin, heading east


def test_intended_probability_of_a_near_certain_state_is_the_rule_on_its_mean():
    means = np.array([[-20.0, 0, 0, 15, 0, 0],    # behind, closing: intended
                      [-20.0, 0, 0, 5, 0, 0],     # behind, falling back: not
                      [20.0, 0, 0, 5, 0, 0],      # ahead: not
                      [-60.0, 0, 0, 15, 0, 0]])   # beyond 50 m: not
    covs = np.broadcast_to(np.eye(6) * 1e-6, (4, 6, 6))
    p = intended_probability(_PS, _VS, means, covs, _RULE)
    want = intended_mask(_PS, _VS, means[:, :3], means[:, 3:], _RULE)
    np.testing.assert_array_equal(p, want.astype(float))


def test_intended_probability_matches_the_gaussian_tail_of_the_radius():
    """Behind and closing for sure, range uncertain along the back axis with σ = 2 m at a mean
    range R − σ: P = Φ(1) = 0.841. The 256 fixed draws give a standard error of
    √(0.84·0.16/256) = 0.023; 4 of them is the tolerance. (A factor L = P instead of its
    Cholesky factor would give Φ(0.5) = 0.69.)"""
    cov = np.diag([4.0, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6])
    mean = np.array([[-(_RULE.radius_m - 2.0), 0, 0, 15, 0, 0]])
    p = intended_probability(_PS, _VS, mean, cov[None], _RULE)[0]
    assert p == pytest.approx(0.8413, abs=4 * 0.023)


def test_intended_probability_on_the_approach_boundary_is_one_half():
    """Zero range rate with an isotropic velocity error: the antithetic draws split it exactly."""
    cov = np.diag([1e-6, 1e-6, 1e-6, 4.0, 4.0, 4.0])
    mean = np.array([[-20.0, 0, 0, 10, 0, 0]])  # same velocity as the sender
    assert intended_probability(_PS, _VS, mean, cov[None], _RULE)[0] == 0.5


def test_intended_probability_with_an_uncertain_sender_matches_independent_sampling():
    """Oracle: brute-force Monte Carlo with fresh independent draws of the candidate and the
    sender (200 000 pairs per candidate, SE ≤ 0.0011). Four candidates behind the sender at
    45–48 m with different closing speeds; the sender's position is uncertain along the axis
    (σ = 4 m) and its velocity by 2 m/s, so the within and approaching tests are both
    uncertain. With 4096 fixed antithetic draws the SE is ≤ 0.5/√2048 = 0.011; the tolerance
    is 4 SE of the two combined. Each candidate is checked on its own (a wrong pairing of sender
    and candidate draws would mix them up), and for the first the exact-sender answer is
    further from the oracle than the tolerance."""
    means = np.array([[-45.0, 1.0, 0.0, 10.5, 0.0, 0.0],
                      [-48.0, -2.0, 1.0, 12.0, 0.0, 0.0],
                      [-46.0, 3.0, 0.0, 9.5, 0.5, 0.0],
                      [-47.0, 0.0, -1.0, 11.0, 0.0, 0.3]])
    cov = np.diag([1.0, 1.0, 1.0, 0.25, 0.25, 0.25])
    sc = np.diag([16.0, 1.0, 1.0, 4.0, 4.0, 1.0])
    got = intended_probability(_PS, _VS, means, np.broadcast_to(cov, (4, 6, 6)), _RULE,
                               n_draws=4096, sender_cov=sc)
    rng = np.random.default_rng(7)
    n = 200_000
    tol = 4 * np.hypot(0.011, 0.0011)
    want = []
    for mean in means:
        x = mean + rng.standard_normal((n, 6)) @ np.sqrt(cov)
        s = np.r_[_PS, _VS] + rng.standard_normal((n, 6)) @ np.sqrt(sc)
        want.append(intended_mask(s[:, :3], s[:, 3:], x[:, :3], x[:, 3:], _RULE).mean())
    np.testing.assert_allclose(got, want, atol=tol)
    assert np.ptp(want) > 2 * tol  # the candidates differ: a mix-up would show
    exact = intended_probability(_PS, _VS, means[:1], cov[None], _RULE, n_draws=4096)[0]
    assert abs(exact - want[0]) > tol


def test_intended_probability_sender_cov_none_is_the_exact_sender():
    mean = np.array([[-30.0, 2.0, 0.0, 12.0, 0.5, 0.0]])
    cov = np.diag([4.0, 4.0, 1.0, 1.0, 1.0, 1.0])[None]
    a = intended_probability(_PS, _VS, mean, cov, _RULE)
    b = intended_probability(_PS, _VS, mean, cov, _RULE, sender_cov=np.zeros((6, 6)))
    np.testing.assert_allclose(a, b, atol=0.01)  # 1e-9 regularisation only
    with pytest.raises(InputError, match="sender_cov"):
        intended_probability(_PS, _VS, mean, cov, _RULE, sender_cov=np.eye(3))


def test_intended_probability_rejects_bad_inputs():
    with pytest.raises(InputError, match="covariances"):
        intended_probability(_PS, _VS, np.zeros((2, 6)), np.zeros((1, 6, 6)), _RULE)
    with pytest.raises(InputError, match="finite"):
        intended_probability(_PS, _VS, np.full((1, 6), np.nan), np.eye(6)[None], _RULE)
    with pytest.raises(InputError, match="semi-definite"):
        intended_probability(_PS, _VS, np.zeros((1, 6)), -np.eye(6)[None], _RULE)
    with pytest.raises(InputError, match="n_draws"):
        intended_probability(_PS, _VS, np.zeros((1, 6)), np.eye(6)[None], _RULE, n_draws=3)
