"""Features, dynamic weights and similarity: brute-force oracles and the degenerate cases."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.features import (
    D_FLOOR,
    ADBatch,
    FeatureSet,
    VDBatch,
    categorical_cosine,
    categorical_vectors,
    gaussian_cosine,
    homogeneous_cosine,
    relative_position,
)
from pipeline.similarity import cost_matrix, feature_weights, prevalence, similarity


def _p_brute(D, rule):
    K = D.shape[0]
    p = np.zeros(K)
    for i in range(K):
        if rule == "distinct":
            p[i] = np.prod([1 - D[i, m] for m in range(K) if m != i])
            continue
        for j in range(K):
            if j == i:
                continue
            prod = 1.0
            for m in range(K):
                if m not in (i, j):
                    prod *= 1 - D[i, m]
            p[i] += D[i, j] * prod
    return p


@pytest.mark.parametrize("rule", ["paper", "distinct"])
def test_prevalence_matches_the_cubic_oracle_including_zero_factors(rule):
    rng = np.random.default_rng(0)
    for K in (0, 1, 2, 3, 7, 12):
        for n_ones in (0, 1, 2, 5):
            D = rng.uniform(0, 1, (K, K))
            D = (D + D.T) / 2
            for _ in range(n_ones if K > 1 else 0):  # exact 1s: zero factors 1 - D
                i, j = rng.choice(K, 2, replace=False)
                D[i, j] = D[j, i] = 1.0
            np.testing.assert_allclose(prevalence(D, rule), _p_brute(D, rule), atol=1e-12)


def test_weights_degenerate_cases():
    # K = 1 (single neighbour): paper rule sums over nothing -> Σw = 0 -> uniform weights
    w = feature_weights(np.ones((3, 1, 1)))
    np.testing.assert_allclose(w, [1 / 3] * 3)
    # K = 0
    np.testing.assert_allclose(feature_weights(np.zeros((2, 0, 0))), [0.5, 0.5])
    # identical features everywhere (D = 1): every factor 1 - D is 0 -> p = 0 -> uniform
    np.testing.assert_allclose(feature_weights(np.ones((2, 4, 4))), [0.5, 0.5])
    # a feature that tells neighbours apart outweighs one that does not (distinct rule)
    D_sep = np.full((5, 5), D_FLOOR)
    D_same = np.full((5, 5), 0.99)
    w = feature_weights(np.stack([D_sep, D_same]), rule="distinct")
    assert w[0] > 0.99 and np.isclose(w.sum(), 1)


def test_cost_and_similarity_match_the_loop():
    rng = np.random.default_rng(1)
    D = rng.uniform(D_FLOOR, 1, (4, 6, 5))
    w = np.array([0.1, 0.2, 0.3, 0.4])
    c = cost_matrix(D, w)
    for i in range(6):
        for j in range(5):
            assert c[i, j] == pytest.approx(sum(w[k] / D[k, i, j] for k in range(4)))
    s = similarity(D, w)
    assert np.all((s > 0) & (s <= 1))
    assert np.allclose(similarity(np.ones((4, 2, 2)), w), 1.0)


def test_gaussian_kernel_is_a_cosine_in_0_1_and_sees_range():
    a = np.array([[0.0, 0, 0], [10, 0, 0], [20, 0, 0], [np.nan] * 3])
    D = gaussian_cosine(a, np.zeros(4), a, np.zeros(4), l0=5.0)
    assert D[0, 0] == 1.0  # zero vectors: defined, identical → 1
    assert D[1, 2] == pytest.approx(np.exp(-0.5 * 100 / 25))
    assert D[1, 2] < 1.0  # same direction, different range: not 1 (a plain cosine gives 1)
    assert (D[3] == 1).all()  # missing: no evidence
    assert D.min() >= D_FLOOR
    H = homogeneous_cosine(a[:3], a[:3], L=5.0)
    assert H[0, 0] == pytest.approx(1.0) and H[1, 2] < 1
    assert np.all((H >= D_FLOOR) & (H <= 1))
    far = homogeneous_cosine(np.array([[100.0, 0, 0]]), np.array([[-100.0, 0, 0]]), L=1.0)
    assert far[0, 0] == D_FLOOR  # negative cosine clipped into (0, 1]


def test_categorical_cosine():
    vocab = {"quad": 0, "hex": 1, "fixed": 2}
    p = categorical_vectors(["quad", "hex", None], np.array([1.0, 0.8, 1.0]), vocab)
    D = categorical_cosine(p, p)
    assert D[0, 0] == pytest.approx(1) and D[0, 1] < 0.3 and D[2, 0] == 1.0
    q = categorical_vectors(["quad"], np.array([1.0]), vocab)
    assert categorical_cosine(q, categorical_vectors(["hex"], np.array([1.0]), vocab))[0, 0] \
        == D_FLOOR


def _vd(pos, wing, colour):
    k = len(pos)
    return VDBatch(np.asarray(pos, float), np.ones(k), np.full((k, 3), np.nan), np.ones(k),
                   wing, np.full(k, 0.9), colour, np.full(k, 0.9))


def test_feature_set_shapes_registry_and_empty():
    fs = FeatureSet.default()
    assert fs.names == ["relative_position", "relative_velocity", "wing_type", "body_colour"]
    vd = _vd([[10, 0, 0], [0, 10, 0]], ["quad", "hex"], ["black", "white"])
    ad = ADBatch(np.array([[10.0, 1, 0], [0, 9, 0], [50, 50, 0]]), np.full(3, 4.0),
                 np.zeros((3, 3)), np.ones(3), ["quad", "hex", "quad"],
                 ["black", "white", "red"], ["a", "b", "c"])
    assert fs.vd_ad(vd, ad).shape == (4, 2, 3)
    assert fs.vd_vd(vd).shape == (4, 2, 2)
    c = cost_matrix(fs.vd_ad(vd, ad), feature_weights(fs.vd_vd(vd)))
    assert c[0].argmin() == 0 and c[1].argmin() == 1
    assert fs.vd_ad(vd, ADBatch(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0),
                                [], [], [])).shape == (4, 2, 0)
    with pytest.raises(InputError):
        fs.register(relative_position())


def test_bad_input_raises():
    with pytest.raises(InputError):
        prevalence(np.ones((2, 3)))
    with pytest.raises(InputError):
        prevalence(np.full((2, 2), np.nan))
    with pytest.raises(InputError):
        prevalence(np.ones((2, 2)), rule="x")
    with pytest.raises(InputError):
        cost_matrix(np.zeros((1, 2, 2)), [1.0])
    with pytest.raises(InputError):
        relative_position(l0=-1.0)


def test_registered_rssi_range_feature():
    from pipeline.features import rssi_range
    from pipeline.pids import ADPID

    fs = FeatureSet([relative_position()])
    fs.register(rssi_range())
    vd = _vd([[10, 0, 0], [0, 100, 0]], [None, None], [None, None])
    cov = np.eye(3)
    pids = [ADPID("a", 0.0, np.zeros(3), cov, rssi_range=100.0, rssi_range_sigma=18.0),
            ADPID("b", 0.0, np.zeros(3), cov)]  # no RSSI range: no evidence
    ad = ADBatch(np.array([[50.0, 50, 0], [50, 50, 0]]), np.ones(2), np.zeros((2, 3)),
                 np.ones(2), [None, None], [None, None], ["a", "b"], pids)
    D = fs.vd_ad(vd, ad)[1]
    assert D[1, 0] > D[0, 0]  # 100 m RSSI range fits the VD P-ID at 100 m better
    assert (D[:, 1] == 1).all()


@pytest.mark.parametrize("w", [[np.nan, 1.0], [-0.5, 1.5], [0.0, 0.0], [np.inf, 0.0]])
def test_cost_matrix_rejects_bad_weights(w):
    with pytest.raises(InputError, match="weights"):
        cost_matrix(np.full((2, 3, 3), 0.5), np.array(w))
