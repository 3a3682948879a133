"""The full-covariance ("mahalanobis") kernel of the continuous features: scipy's Gaussian
density as the oracle, its isotropic limit, and what it is for — telling a neighbour off the
camera's bearing from the target at a wrong box-size range."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from pipeline.errors import InputError
from pipeline.features import (
    D_FLOOR,
    ADBatch,
    FeatureSet,
    VDBatch,
    gaussian_cosine,
    mahalanobis_cosine,
    relative_position,
)
from pipeline.mucm import convert


def _spd(rng, n, d=3):
    A = rng.normal(size=(n, d, d))
    return A @ A.transpose(0, 2, 1) + 0.1 * np.eye(d)


def test_kernel_is_the_gaussian_likelihood_ratio_of_the_difference():
    """D = N(e; 0, S) / N(0; 0, S) with S = ℓ0² I + Σa + Σb, from scipy's density."""
    rng = np.random.default_rng(3)
    a, b = rng.normal(0, 2, (5, 3)), rng.normal(0, 2, (4, 3))
    Ca, Cb = _spd(rng, 5), _spd(rng, 4)
    l0 = 0.7
    D = mahalanobis_cosine(a, Ca, b, Cb, l0)
    for i in range(5):
        for j in range(4):
            S = Ca[i] + Cb[j] + l0**2 * np.eye(3)
            ref = multivariate_normal(np.zeros(3), S)
            want = max(ref.pdf(a[i] - b[j]) / ref.pdf(np.zeros(3)), D_FLOOR)
            assert D[i, j] == pytest.approx(want, rel=1e-10)


def test_isotropic_covariances_reduce_to_the_gaussian_kernel():
    rng = np.random.default_rng(4)
    a, b = rng.normal(0, 3, (6, 3)), rng.normal(0, 3, (3, 3))
    va, vb = rng.uniform(0.1, 4, 6), rng.uniform(0.1, 4, 3)
    eye = np.eye(3)
    D = mahalanobis_cosine(a, va[:, None, None] * eye, b, vb[:, None, None] * eye, 1.0)
    np.testing.assert_allclose(D, gaussian_cosine(a, va, b, vb, 1.0), rtol=1e-12)


def test_missing_rows_give_no_evidence():
    a = np.array([[1.0, 2, 3], [np.nan, 0, 0]])
    Ca = np.stack([np.eye(3), np.eye(3)])
    b = np.array([[1.0, 2, 3]])
    Cb = np.full((1, 3, 3), np.nan)  # a beacon without the quantity
    D = mahalanobis_cosine(a, Ca, b, Cb, 1.0)
    np.testing.assert_array_equal(D, np.ones((2, 1)))


def _camera_batch(r, theta, phi, sigma_ln):
    """VD points of a camera: sharp bearing (0.3°), range error σ_ln relative."""
    pos, R = convert(np.asarray(r, float), np.asarray(theta, float), np.asarray(phi, float),
                     sigma_ln * np.asarray(r, float), np.full(len(r), np.radians(0.3)),
                     np.full(len(r), np.radians(0.3)))
    k = len(r)
    return VDBatch(pos, np.trace(R, axis1=1, axis2=2) / 3, np.full((k, 3), np.nan), np.zeros(k),
                   [None] * k, np.ones(k), [None] * k, np.ones(k), position_cov=R)


def test_full_covariance_tells_the_bearing_from_the_range():
    """A target at 60 m measured 15 % long (one σ of a box-size range) against a neighbour 6° off
    its bearing at the measured range: the full covariance prefers the target, the mean
    per-axis variance prefers the neighbour."""
    vd = _camera_batch([69.0], [0.0], [0.0], 0.15)
    target = np.array([60.0, 0.0, 0.0])
    neighbour = 69.0 * np.array([np.cos(np.radians(6)), np.sin(np.radians(6)), 0.0])
    cov = np.stack([np.eye(3) * 2.25] * 2)  # GNSS beacons, 1.5 m per axis
    ad = ADBatch(np.stack([target, neighbour]), np.full(2, 2.25), np.full((2, 3), np.nan),
                 np.zeros(2), [None] * 2, [None] * 2, ["target", "neighbour"],
                 position_cov=cov)
    full = relative_position(kernel="mahalanobis").vd_ad(vd, ad)[0]
    iso = relative_position(kernel="gaussian").vd_ad(vd, ad)[0]
    assert full[0] > 5 * full[1]
    assert iso[1] > iso[0]


def test_feature_set_and_bad_covariances():
    fs = FeatureSet.default("mahalanobis")
    vd = _camera_batch([30.0, 40.0], [0.0, 0.5], [0.0, 0.1], 0.1)
    assert fs.vd_vd(vd).shape == (4, 2, 2)
    bad = relative_position(kernel="mahalanobis")
    with pytest.raises(InputError, match="covariances"):
        bad.vd_vd(VDBatch(vd.position, vd.position_var, vd.velocity, vd.velocity_var,
                          vd.wing, vd.wing_conf, vd.colour, vd.colour_conf,
                          position_cov=np.zeros((2, 2, 2))))
