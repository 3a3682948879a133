"""Range-scale registration (pipeline.range_scale) and its use in the DPI mapper."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.mapper import DPIMapper, MapperConfig
from pipeline.pids import ADPID, VDPID, ObserverState, PolarMeasurement
from pipeline.range_scale import RangeScaleRegistration

SIG_K, WHITE, RSSI_LN = 0.12, 0.02, 0.17


def _pm(r, bias=SIG_K):
    return PolarMeasurement(r, 0.3, -0.2, WHITE * r, 1e-3, 1e-3, range_bias_sigma=bias)


def test_constant_scale_estimate_is_the_conjugate_gaussian_posterior(rng):
    """τ → ∞: the filter must equal the closed-form posterior of a constant k with prior
    N(0, σ_k²) and N independent comparisons m_i of variance w (textbook conjugate update)."""
    reg = RangeScaleRegistration(tau=1e12)
    k_true, r = 0.11, 9.0
    m = []
    for i in range(14):
        rssi = r * math.exp(rng.normal(0, RSSI_LN))
        raw = _pm(r * math.exp(k_true + rng.normal(0, WHITE)))
        assert reg.update(raw, "camera", float(i), rssi, RSSI_LN)
        m.append(math.log(raw.r / rssi))
    w = WHITE**2 + RSSI_LN**2
    post_var = 1 / (1 / SIG_K**2 + len(m) / w)
    k, P = reg.scale("camera")
    assert P == pytest.approx(post_var, rel=1e-9)
    assert k == pytest.approx(post_var * sum(m) / w, rel=1e-9)


def test_registration_error_matches_its_variance_by_monte_carlo(rng):
    """k drawn from the prior and moved as the Gauss–Markov model says: the estimate's error
    variance must equal the filter's P (2000 runs: the sample variance has a relative standard
    error √(2/2000) = 3.2 %; 15 % is 4.7 of them) and its mean must be 0 (4 SE)."""
    tau, n_runs = 5.0, 2000
    errs, Ps = [], []
    for _ in range(n_runs):
        reg = RangeScaleRegistration(tau=tau)
        k = rng.normal(0, SIG_K)
        for i in range(10):
            t = float(i)
            if i:
                a = math.exp(-1.0 / tau)
                k = a * k + math.sqrt(1 - a * a) * SIG_K * rng.normal()
            rssi = 8.0 * math.exp(rng.normal(0, RSSI_LN))
            reg.update(_pm(8.0 * math.exp(k + rng.normal(0, WHITE))), "camera", t, rssi, RSSI_LN)
        kh, P = reg.scale("camera")
        errs.append(kh - k)
        Ps.append(P)
    errs = np.array(errs)
    assert np.var(errs) == pytest.approx(np.mean(Ps), rel=0.15)
    assert abs(errs.mean()) < 4 * math.sqrt(np.mean(Ps) / n_runs)


def test_correct_divides_the_range_by_the_scale_and_leaves_the_filter_alone():
    reg = RangeScaleRegistration(tau=10.0)
    raw = VDPID(t=0.0, polar=_pm(10.0))
    same = reg.correct([raw], 0.0)[0]  # before any comparison: k̂ = 0, P = σ_k²
    assert same.polar.r == 10.0 and same.polar.range_bias_sigma == pytest.approx(SIG_K)
    assert same.polar.sigma_r == pytest.approx(raw.polar.sigma_r, rel=1e-12)  # white stays
    assert same.polar.total_sigma_r == pytest.approx(raw.polar.total_sigma_r, rel=1e-12)
    reg.update(raw.polar, "camera", 0.0, 8.0, RSSI_LN)
    k, P = reg.scale("camera")
    c1 = reg.correct([raw], 1.0)[0]
    a = math.exp(-0.1)
    assert c1.polar.r == pytest.approx(10.0 * math.exp(-a * k), rel=1e-12)
    P1 = a * a * P + (1 - a * a) * SIG_K**2
    assert c1.polar.sigma_r == pytest.approx(c1.polar.r * WHITE)
    assert c1.polar.range_bias_sigma == pytest.approx(math.sqrt(P1))  # the remaining scale σ
    assert c1.polar.total_sigma_r == pytest.approx(c1.polar.r * math.hypot(WHITE, math.sqrt(P1)))
    assert reg.scale("camera") == (k, P)  # correct() predicted a copy
    radar = VDPID(t=0.0, polar=PolarMeasurement(5.0, 0.0, 0.0, 0.2, 0.01, 0.01), source="radar")
    assert reg.correct([radar], 1.0)[0] is radar  # no declared bias: untouched


def test_bad_inputs_raise_typed_errors():
    with pytest.raises(InputError, match="tau"):
        RangeScaleRegistration(tau=0.0)
    with pytest.raises(InputError, match="range_scale_tau"):
        MapperConfig(range_scale_tau=-1.0)
    with pytest.raises(InputError, match="range_bias_sigma"):
        PolarMeasurement(5.0, 0.0, 0.0, 0.2, 0.01, 0.01, range_bias_sigma=float("nan"))
    reg = RangeScaleRegistration()
    assert not reg.update(_pm(5.0), "camera", 0.0, 0.0, RSSI_LN)  # no RSSI range: nothing
    assert reg.updates == 0


def _scene(registration: bool, seed: int, k_true: float = 0.11, seconds: int = 20):
    """A neighbour hovering 9.6 m away seen by a camera whose range is e^k_true too long, and
    its 1 Hz beacons with an unbiased RSSI range; returns the final range error [m]."""
    rng = np.random.default_rng(seed)
    m = DPIMapper(MapperConfig(range_scale_tau=1e6 if registration else None))
    tgt = np.array([8.0, -5.0, 2.0])
    r = float(np.linalg.norm(tgt))
    th, ph = math.atan2(tgt[1], tgt[0]), math.asin(tgt[2] / r)
    for i in range(30 * seconds):
        t = i / 30
        obs = ObserverState(t=t, position=np.zeros(3), position_cov=np.eye(3) * 1e-4)
        rv = r * math.exp(k_true + rng.normal(0, WHITE))
        vd = [VDPID(t=t, polar=PolarMeasurement(rv, th, ph, WHITE * rv, 1e-3, 1e-3,
                                                range_bias_sigma=SIG_K), wing_type="hex")]
        ad = []
        if i % 30 == 0:
            rr = r * math.exp(rng.normal(0, RSSI_LN))
            ad = [ADPID(d_id="10.0.0.2", t=t, position=tgt + rng.normal(0, [1.5, 1.5, 3.0]),
                        position_cov=np.diag([2.34, 2.34, 9.25]), airframe="hex",
                        rssi_range=rr, rssi_range_sigma=RSSI_LN * rr)]
        m.step(t, obs, vd, ad)
    tr = [x for x in m.tracks if x.d_id == "10.0.0.2"]
    assert tr, "the neighbour must be mapped"
    return float(np.linalg.norm(tr[0].position)) - r


@pytest.mark.slow
def test_mapper_removes_a_camera_range_bias_with_rssi():
    """Legacy: the track inherits the camera's bias, ≈ (e^0.11 − 1)·9.6 = 1.1 m. Registered:
    after 20 beacons the posterior σ of k is (1/0.12² + 20/0.171²)^-½ = 0.036, so the error is
    ≈ 0.35 m (1σ) at 9.6 m; the mean over 6 seeds must be under half the legacy error."""
    legacy = [_scene(False, s) for s in range(6)]
    reg = [_scene(True, s) for s in range(6)]
    assert np.mean(legacy) == pytest.approx((math.exp(0.11) - 1) * 9.64, abs=0.2)
    assert np.mean(np.abs(reg)) < 0.5 * np.mean(np.abs(legacy))


def test_registration_changes_nothing_before_the_first_beacon(rng):
    """Before any comparison the corrected σ is the folded one: tracks equal the unregistered
    mapper's exactly."""
    a, b = DPIMapper(), DPIMapper(MapperConfig(range_scale_tau=None))
    for i in range(20):
        t = i / 30
        obs = ObserverState(t=t, position=np.zeros(3))
        vd = [VDPID(t=t, polar=_pm(9.0 * math.exp(rng.normal(0, 0.05))))]
        ta, tb = a.step(t, obs, vd), b.step(t, obs, vd)
        assert len(ta) == len(tb)
        for x, y in zip(ta, tb, strict=True):
            np.testing.assert_array_equal(x.x, y.x)
            np.testing.assert_array_equal(x.P, y.P)


def test_a_source_tighter_than_rssi_can_tell_keeps_its_own_scale():
    """Registration only where RSSI informs the scale: over one time constant τ about
    ``beacon_hz·τ`` comparisons of variance σ_m² arrive; a prior σ_k² below σ_m²/(beacon_hz·τ)
    is not registered (its comparisons are skipped and its ranges pass unchanged)."""
    tau, hz, rssi = 10.0, 1.0, 0.18
    sm2 = WHITE**2 + rssi**2
    tight = math.sqrt(0.9 * sm2 / (hz * tau))  # just below the information of the comparisons
    loose = math.sqrt(1.1 * sm2 / (hz * tau))
    reg = RangeScaleRegistration(tau, hz)
    for k in range(5):
        assert not reg.update(_pm(10.0, tight), "learned", float(k), 9.0, rssi)
        assert reg.update(_pm(10.0, loose), "box", float(k), 9.0, rssi)
    assert reg.skipped == 5 and reg.updates == 5
    p = VDPID(t=5.0, polar=_pm(10.0, tight), source="learned")
    assert reg.correct([p], 5.0)[0].polar.r == 10.0
    assert reg.correct([VDPID(t=5.0, polar=_pm(10.0, loose), source="box")],
                       5.0)[0].polar.r < 10.0  # RSSI says 9 m: the scale came down
