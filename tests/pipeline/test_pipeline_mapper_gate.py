"""BIM's optional position gate (MapperConfig.bim_position_gate) on hand-built scenes.

Oracle: the gate radius computed here from scipy's χ²₃ quantile and the variances the mapper
documents (VD: trace(R)/3 of the VD point with ``bim_input="measurement"``; AD: trace of the
beacon's position_cov / 3, beacon stamped at t so no extrapolation, observer position exact)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from pipeline import mapper as mp
from pipeline.errors import InputError
from pipeline.pids import ADPID, VDPID, ObserverState

GNSS = np.diag([4.0, 4.0, 9.0])
OBS = ObserverState(1.0, np.zeros(3), np.zeros(3), 0.0)


def _vd(p, wing="quad", colour="red"):
    return VDPID(1.0, position=np.asarray(p, float), position_cov=np.eye(3), wing_type=wing,
                 colour=colour)


def _ad(d, p, wing="quad", colour="red"):
    return ADPID(d, 1.0, np.asarray(p, float), GNSS, np.zeros(3), np.eye(3) * 0.01, wing,
                 colour)


def _mapped(config, vd, ad):
    m = mp.DPIMapper(config)
    tracks = m.step(1.0, OBS, vd, ad)
    return {tr.vd_index: tr.d_id for tr in tracks}, m


def test_far_beacon_takes_a_track_without_the_gate_and_not_with_it():
    # Two VD points 28 m apart: under the paper's weight rule each differs from the other in
    # position, so the position feature gets ~0 weight and labels decide. A beacon 100 m from
    # both, with the first point's labels, is then mapped onto it (the flaw the gate fixes).
    vd = [_vd([20, 0, 0]), _vd([0, 20, 0], "hex", "white")]
    ad = [_ad("far", [100, 100, 0])]
    plain, _ = _mapped(mp.MapperConfig(bim_input="measurement"), vd, ad)
    assert plain[0] == "far"
    gated, m = _mapped(mp.MapperConfig(bim_input="measurement", bim_position_gate=0.9999),
                       vd, ad)
    assert gated == {0: None, 1: None}
    assert m.counters["bim_gated_pairs"] == 2
    # a beacon where the point is still maps
    near, _ = _mapped(mp.MapperConfig(bim_input="measurement", bim_position_gate=0.9999),
                      vd, [*ad, _ad("near", [21, 0.5, 0])])
    assert near[0] == "near" and near[1] is None


@pytest.mark.parametrize("p", [0.99, 0.9999])
def test_gate_radius_is_the_chi2_quantile(p):
    var = 1.0 + np.trace(GNSS) / 3  # VD trace(I)/3 + AD trace(GNSS)/3 (module docstring)
    radius = np.sqrt(chi2.ppf(p, 3) * var)
    # match_gate huge: only the position gate decides
    cfg = mp.MapperConfig(bim_input="measurement", bim_position_gate=p, match_gate=1e12)
    u = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    for f, mapped in ((0.99, True), (1.01, False)):
        got, _ = _mapped(cfg, [_vd([30, 0, 0])], [_ad("x", np.array([30, 0, 0]) + f * radius * u)])
        assert (got[0] == "x") is mapped, (p, f)


def test_default_is_no_gate_and_bad_values_are_refused():
    assert mp.MapperConfig().bim_position_gate is None
    for bad in (0.0, 1.0, -0.1, "0.9", float("nan")):
        with pytest.raises(InputError, match="bim_position_gate"):
            mp.MapperConfig(bim_position_gate=bad)


def test_full_covariance_gate_is_the_chi2_test_of_the_difference():
    """``bim_covariance="full"``: a pair is out when Δᵀ(Σ_vd + Σ_ad)⁻¹Δ > χ²₃⁻¹(p), checked
    pair by pair with numpy's inverse against BIMMapper's batched solve."""
    from pipeline.bim_mapping import BIMMapper
    from pipeline.features import ADBatch, FeatureSet, VDBatch

    rng = np.random.default_rng(5)
    cfg = mp.MapperConfig(bim_position_gate=0.99, bim_covariance="full")
    bim = BIMMapper(cfg, FeatureSet.default("mahalanobis"), None, {"bim_gated_pairs": 0})
    A = rng.normal(size=(4, 3, 3))
    Cv = A @ A.transpose(0, 2, 1) + 0.5 * np.eye(3)
    Ca = np.stack([GNSS] * 5)
    pv, pa = rng.normal(0, 4, (4, 3)), rng.normal(0, 4, (5, 3))
    vd = VDBatch(pv, np.trace(Cv, axis1=1, axis2=2) / 3, np.full((4, 3), np.nan), np.zeros(4),
                 [None] * 4, np.ones(4), [None] * 4, np.ones(4), position_cov=Cv)
    ad = ADBatch(pa, np.full(5, np.trace(GNSS) / 3), np.full((5, 3), np.nan), np.zeros(5),
                 [None] * 5, [None] * 5, [str(j) for j in range(5)], position_cov=Ca)
    out = bim._implausible(vd, ad)
    want = np.array([[(pv[i] - pa[j]) @ np.linalg.inv(Cv[i] + Ca[j]) @ (pv[i] - pa[j])
                      > chi2.ppf(0.99, 3) for j in range(5)] for i in range(4)])
    np.testing.assert_array_equal(out, want)
    assert 0 < want.sum() < want.size  # both outcomes occur in this draw


def test_bim_covariance_is_checked():
    with pytest.raises(InputError, match="bim_covariance"):
        mp.MapperConfig(bim_covariance="diagonal")
