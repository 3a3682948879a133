"""Learned range head: geometry against OpenCV/textbook oracles, crops, loss, σ scale, files,
typed errors (no rendering: fast)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from scipy import stats

from detectors.errors import BoxError, DatasetError, ImageError, ModelConfigError, WeightsError
from detectors.range_head import (
    RANGE_HEAD_PATH,
    CropConfig,
    HeadConfig,
    RangeHead,
    RangeNet,
    box_geometry,
    crop_from_super,
    crop_homography,
    gaussian_nll,
    super_crop,
)
from detectors.range_train import BoxNoise, fit_sigma_scale
from detectors.vd_features import RANGE_MODEL_PATH, RangeModel, vd_features
from detectors.yolo.infer import Detection
from testbed.sensing.camera import CameraIntrinsics
from testbed.sensing.render import gimbal_rotation

K = CameraIntrinsics().K
R_LEVEL = gimbal_rotation(0.3, 0.1, 0.0)


def test_angular_extent_matches_opencv_rays(rng):
    """w_ang/h_ang are the angles between the rays through the box's edge midpoints; oracle:
    the same rays from cv2.undistortPoints (no distortion) and arccos of their dot product."""
    for _ in range(50):
        x0, y0 = rng.uniform(0, 560), rng.uniform(0, 400)
        box = np.array([x0, y0, x0 + rng.uniform(2, 80), y0 + rng.uniform(2, 80)])
        g = box_geometry(box, 0, K, R_LEVEL, (480, 640))
        u, v = 0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3])
        pts = np.array([[box[0], v], [box[2], v], [u, box[1]], [u, box[3]]], np.float64)
        n = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, None).reshape(-1, 2)
        rays = np.c_[n, np.ones(4)]
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        assert g.w_ang == pytest.approx(math.acos(rays[0] @ rays[1]), rel=1e-6, abs=1e-9)
        assert g.h_ang == pytest.approx(math.acos(rays[2] @ rays[3]), rel=1e-6, abs=1e-9)


def test_angular_extent_removes_the_off_axis_bias_exactly():
    """A sphere of diameter D at range r, centred α off the axis in the horizontal plane: its
    image's horizontal extremes are the tangent rays at α ± δ, δ = asin(D/2r) (tangent cone), so
    the box spans f·tan(α ± δ). w_ang must be 2δ exactly; L/f overstates it by ≈ 1/cos²α."""
    f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    D, r = 1.5, 10.0
    d = math.asin(D / (2 * r))
    for alpha in (0.0, 0.2, 0.4, 0.6):
        x1, x2 = cx + f * math.tan(alpha - d), cx + f * math.tan(alpha + d)
        box = np.array([x1, cy - 5.0, x2, cy + 5.0])
        g = box_geometry(box, 1, K, R_LEVEL, (480, 640))
        assert g.w_ang == pytest.approx(2 * d, rel=1e-9)
        px = (x2 - x1) / f
        assert px / (2 * d) == pytest.approx(1 / math.cos(alpha) ** 2, rel=0.01)


def test_crop_centres_the_box_and_inference_crop_is_a_shift_of_the_super_crop(rng):
    """The box centre maps to the crop centre ((s − 1)/2); the box fills 1/margin of the crop's
    larger side; for the box the super crop was made around, the second warp is an exact integer
    shift (the crop equals the centre of the super crop)."""
    cfg = CropConfig()
    frame = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    for scale_case in ((300, 200, 330, 215), (100, 80, 220, 200)):  # small (no area), large
        box = np.array(scale_case, float)
        g = box_geometry(box, 0, K, R_LEVEL, frame.shape[:2])
        H = crop_homography(K, g, cfg.size, cfg)
        c = H @ np.array([0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]), 1.0])
        assert c[:2] / c[2] == pytest.approx([0.5 * (cfg.size - 1)] * 2, abs=1e-9)
        sup, Hs = super_crop(frame, K, g, cfg)
        crop = crop_from_super(sup, Hs, K, g, cfg)
        q = cfg.size // 2
        assert np.array_equal(crop, sup[q : q + cfg.size, q : q + cfg.size])
        corners = np.array([[box[0], box[1], 1], [box[2], box[3], 1]]) @ H.T
        span = np.abs(corners[1, :2] / corners[1, 2] - corners[0, :2] / corners[0, 2]).max()
        assert span == pytest.approx(cfg.size / cfg.margin, rel=0.02)


def test_gaussian_nll_matches_scipy_logpdf(rng):
    mu, ls, y = rng.normal(0, 0.3, 64), rng.uniform(-4, 0.5, 64), rng.normal(0, 0.3, 64)
    ours = float(gaussian_nll(torch.tensor(np.c_[mu, ls]), torch.tensor(y)))
    ref = -np.mean(stats.norm.logpdf(y, mu, np.exp(ls))) - 0.5 * math.log(2 * math.pi)
    assert ours == pytest.approx(ref, rel=1e-9)


def test_sigma_scale_recovers_a_known_scale(rng):
    """z ~ N(0, 2²): the coverage-matched k is 2. With n = 20 000 the coverages have SE
    ≤ 0.0033, which moves k by ≤ ≈ 1.5 %; tolerance 4 %."""
    assert fit_sigma_scale(rng.normal(0, 2.0, 20_000)) == pytest.approx(2.0, rel=0.04)
    with pytest.raises(DatasetError):
        fit_sigma_scale(np.ones(5))


def test_box_noise_resamples_the_residuals_of_the_same_box_size(rng):
    """Residuals +0.1 for small boxes, −0.1 for large: a small box must draw ≈ +0.1 (up to the
    smoothing bandwidth, here 0 since the residuals within a bin are constant)."""
    lnl = np.r_[np.full(60, math.log(8.0)), np.full(60, math.log(120.0))]
    res = np.r_[np.full((60, 4), 0.1), np.full((60, 4), -0.1)]
    noise = BoxNoise(res, lnl, np.array([[9, 1], [2, 8]]))
    assert noise.sample(rng, 8.0) == pytest.approx([0.1] * 4)
    assert noise.sample(rng, 150.0) == pytest.approx([-0.1] * 4)
    draws = [noise.draw_class(rng, 0) for _ in range(4000)]
    # P(detected 1 | true 0) = 0.1; binomial SE 0.0047, tolerance 4 SE
    assert np.mean(draws) == pytest.approx(0.1, abs=0.019)
    with pytest.raises(DatasetError):
        BoxNoise(res[:5], lnl[:5], np.eye(2))


def test_head_save_load_roundtrip_and_budget(tmp_path, rng):
    torch.manual_seed(3)
    head = RangeHead(RangeNet(HeadConfig()), (1.4284, 1.7588), 1.3, {"note": "x"})
    assert head.n_parameters() < 100_000
    path = head.save(tmp_path / "h.pt")
    again = RangeHead.load(path)
    frame = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    a = head.estimate(frame, np.array([200, 150, 260, 190.0]), 1, K, R_LEVEL)
    b = again.estimate(frame, np.array([200, 150, 260, 190.0]), 1, K, R_LEVEL)
    assert a == b and again.sigma_scale == 1.3 and again.info == {"note": "x"}


def test_shipped_head_is_small_and_selected_by_default():
    """The replay calls RangeModel.load(): it must carry the shipped head; box_only() and
    load(head=None) give the box-size fallback."""
    assert RANGE_HEAD_PATH.exists() and RANGE_HEAD_PATH.stat().st_size < 1024 * 1024
    model = RangeModel.load()
    assert model.estimator == "learned" and model.head.n_parameters() < 100_000
    assert model.box_only().estimator == "box_size"
    assert RangeModel.load(head=None).estimator == "box_size"
    assert model.box_only() == model  # the constants are the same model


def test_learned_vd_features_differ_from_box_size_and_keep_fields(rng):
    frame = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    det = Detection((300.0, 200.0, 340.0, 224.0), 0.9, 0)
    learned = vd_features(det, frame, K, R_LEVEL, RangeModel.load())
    box = vd_features(det, frame, K, R_LEVEL, RangeModel.load().box_only())
    assert learned.range_m > 0 and learned.sigma_range > 0
    assert learned.azimuth == box.azimuth and learned.elevation == box.elevation
    assert learned.range_m != box.range_m


def test_bad_inputs_raise_typed_errors(tmp_path, rng):
    head = RangeHead(RangeNet(), (1.4284, 1.7588))
    frame = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    good = np.array([10.0, 10.0, 40.0, 30.0])
    with pytest.raises(BoxError):
        head.estimate(frame, np.array([40.0, 10.0, 10.0, 30.0]), 0, K, R_LEVEL)
    with pytest.raises(BoxError):
        head.estimate(frame, np.array([10.0, np.nan, 40.0, 30.0]), 0, K, R_LEVEL)
    with pytest.raises(BoxError):
        head.estimate(frame, good, 2, K, R_LEVEL)
    with pytest.raises(ImageError):
        head.estimate(frame.astype(np.float32), good, 0, K, R_LEVEL)
    with pytest.raises(ImageError):
        head.estimate(frame[..., 0], good, 0, K, R_LEVEL)
    with pytest.raises(ModelConfigError):
        CropConfig(size=10)
    with pytest.raises(ModelConfigError):
        RangeHead(RangeNet(), (1.4, -1.0))
    with pytest.raises(WeightsError):
        RangeHead.load(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(WeightsError):
        RangeHead.load(tmp_path / "junk.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(WeightsError):
        RangeHead.load(tmp_path / "other.pt")
    with pytest.raises(WeightsError):
        RangeModel.load(RANGE_MODEL_PATH, head=tmp_path / "missing.pt")
    with pytest.raises(BoxError):
        box_geometry(good, 2, K, R_LEVEL, (480, 640))
    geom = box_geometry(good, 0, K, R_LEVEL, (480, 640))  # the good box is accepted as it is
    assert not geom.truncated  # 10 px from the frame's edges
    assert geom.features[0] == pytest.approx(math.log(30.0 / 32.0))  # log(longer side / 32 px)
    assert geom.features[1] == pytest.approx(math.log(30.0 / 20.0))  # log(w / h)
