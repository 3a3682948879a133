"""VD features from a box: bearing geometry, range-from-size model, calibration error, colour."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from detectors.errors import BoxError, DatasetError
from detectors.vd_features import (
    CalibrationError,
    CalibrationSigma,
    RangeModel,
    body_colour,
    fit_range_model,
    range_from_box,
    vd_features,
)
from detectors.yolo.infer import Detection
from testbed.sensing.camera import CameraIntrinsics, CameraPose, project_points
from testbed.sensing.render import gimbal_rotation

K = CameraIntrinsics().K
MODEL = RangeModel(
    c=(0.8, 0.9), b=(1.0, 1.5), sigma_ln=(0.1, 0.08), centre_px=0.7, spans_m=(1.4284, 1.7588)
)


def _box_around(uv, half=6.0):
    return (uv[0] - half, uv[1] - half, uv[0] + half, uv[1] + half)


def test_bearing_of_a_box_centre_is_the_direction_to_the_point(rng):
    frame = np.full((480, 640, 3), 128, np.uint8)
    cam = np.array([3.0, -2.0, 15.0])
    for _ in range(50):
        R = gimbal_rotation(
            rng.uniform(-math.pi, math.pi), rng.uniform(-0.6, 0.6), rng.normal(0, 0.05)
        )
        p = cam + R @ np.array([rng.uniform(-8, 8), rng.uniform(-6, 6), rng.uniform(10, 40)])
        uv, _ = project_points(p[None], K, CameraPose(cam, R))
        f = vd_features(Detection(_box_around(uv[0]), 0.9, 1), frame, K, R, MODEL)
        d = p - cam  # oracle: the ENU vector itself
        assert f.azimuth == pytest.approx(math.atan2(d[1], d[0]), abs=1e-9)
        assert f.elevation == pytest.approx(math.asin(d[2] / np.linalg.norm(d)), abs=1e-9)
        u = f.relative_position / np.linalg.norm(f.relative_position)
        assert np.allclose(u, d / np.linalg.norm(d), atol=1e-9)


def test_range_inverts_the_box_size_model():
    f = K[0, 0]
    for cls in (0, 1):
        for r in (3.0, 12.0, 70.0):
            L = MODEL.c[cls] * f * MODEL.spans_m[cls] / r + MODEL.b[cls]
            box = (100.0, 100.0, 100.0 + L, 100.0 + 0.4 * L)
            est, sig = range_from_box(np.array(box), cls, f, MODEL)
            assert est == pytest.approx(r, rel=1e-12)
            assert sig == pytest.approx(r * MODEL.sigma_ln[cls])


def test_fit_range_model_recovers_known_constants():
    """Samples drawn from L = c·fS/r + b with multiplicative shape noise σ = 0.1 (log-uniform
    range 3–80 m, 1000 per class): the fit must find c within 3 % and b within 0.6 px (their
    standard errors from the far samples, L ≈ 8–15 px: ≈ 0.5 % and ≈ 0.2 px) and σ_ln of
    ln(r̂/r) near 0.1."""
    g = np.random.default_rng(3)
    spans = (1.4284, 1.7588)
    truth = {0: (0.82, 1.2), 1: (0.9, 0.8)}
    samples = []
    f = 453.0
    for cls, (c, b) in truth.items():
        for r in np.exp(g.uniform(math.log(3), math.log(80), 1000)):
            L = c * f * spans[cls] / r * math.exp(g.normal(0, 0.1)) + b
            samples.append((cls, np.array([0, 0, L, L / 2]), f, float(r)))
    m = fit_range_model(samples, spans, 0.7)
    for cls, (c, b) in truth.items():
        assert m.c[cls] == pytest.approx(c, rel=0.03)
        assert m.b[cls] == pytest.approx(b, abs=0.6)
        assert 0.07 < m.sigma_ln[cls] < 0.14
    with pytest.raises(DatasetError):
        fit_range_model(samples[:5], spans, 0.7)


def test_calibration_error_draws_are_seeded_and_have_the_documented_sigma():
    s = CalibrationSigma()
    a = CalibrationError.draw(np.random.default_rng(9), s)
    assert a == CalibrationError.draw(np.random.default_rng(9), s)
    g = np.random.default_rng(1)
    draws = [CalibrationError.draw(g, s) for _ in range(4000)]
    arr = np.array([[d.focal_rel, d.dcx, d.dcy, *d.rot_cam] for d in draws])
    want = [
        s.focal_rel,
        s.principal_px,
        s.principal_px,
        *np.radians([s.gimbal_pitch_deg, s.gimbal_yaw_deg, s.gimbal_roll_deg]),
    ]
    # the sample std of 4000 normal draws has relative standard error 1/√(2·4000) ≈ 1.1 %: 5 %
    assert np.allclose(arr.std(axis=0), want, rtol=0.05)
    assert np.all(np.abs(arr.mean(axis=0)) < 4 * np.array(want) / math.sqrt(4000))


def test_calibration_error_moves_bearing_and_range_as_modelled():
    frame = np.full((480, 640, 3), 128, np.uint8)
    R = gimbal_rotation(0.3, 0.0, 0.0)  # level camera
    uv = K[:2, 2]  # boresight pixel
    det = Detection(_box_around(uv, 20.0), 0.9, 0)
    base = vd_features(det, frame, K, R, MODEL)
    yaw = math.radians(0.5)
    # a camera rotated about its own y (down) axis by +δ turns the boresight towards image +x,
    # i.e. clockwise seen from above: the azimuth of the boresight falls by δ (level camera)
    f_yaw = vd_features(det, frame, K, R, MODEL, CalibrationError(rot_cam=(0.0, yaw, 0.0)))
    assert f_yaw.azimuth - base.azimuth == pytest.approx(-yaw, abs=1e-9)
    assert f_yaw.elevation == pytest.approx(base.elevation, abs=1e-9)
    f_f = vd_features(det, frame, K, R, MODEL, CalibrationError(focal_rel=0.01))
    assert f_f.range_m / base.range_m == pytest.approx(1.01, rel=1e-12)  # r̂ ∝ f̂
    # a principal-point offset of +Δ px moves the bearing by −Δ/f rad (near the boresight)
    f_c = vd_features(det, frame, K, R, MODEL, CalibrationError(dcx=2.0))
    assert f_c.azimuth - base.azimuth == pytest.approx(2.0 / K[0, 0], rel=1e-3)


def test_body_colour_of_a_disc_on_a_textured_background(rng):
    img = (rng.uniform(0.45, 0.55, (120, 160, 3)) * 255).astype(np.uint8)
    img[..., 2] = 200  # bluish sky
    col = (30, 32, 36)  # near-black hexacopter
    cv2.circle(img, (80, 60), 15, col, -1)
    rgb, sig, n = body_colour(img, np.array([64.5, 44.5, 95.5, 75.5]))
    # the disc fills π/4 of its box; every disc pixel is exactly col: the median is col
    assert np.allclose(rgb * 255, col, atol=1.0)
    assert n >= 0.7 * math.pi * 15**2
    assert (sig * 255 < 3).all()
    with pytest.raises(BoxError):
        body_colour(img, np.array([500.0, 500, 510, 510]))
    with pytest.raises(BoxError):
        vd_features(Detection((5.0, 5.0, 5.0, 9.0), 0.5, 0), img, K, np.eye(3), MODEL)


def test_range_error_splits_into_correlated_and_white_parts_that_add_up():
    """σ_range² = (r̂·range_bias_sigma)² + σ_white² with range_bias_sigma² = ρσ_ln² + σ_f²
    (ρ the model's correlated fraction for the box-size estimator, σ_f the focal σ)."""
    frame = np.full((480, 640, 3), 128, np.uint8)
    det = Detection(_box_around(K[:2, 2], 20.0), 0.9, 0)
    f = vd_features(det, frame, K, gimbal_rotation(0.3, 0.0, 0.0), MODEL)
    rho = MODEL.correlated_fraction[0]
    s_ln = MODEL.sigma_ln[0]
    s_f = CalibrationSigma().focal_rel
    assert f.range_bias_sigma == pytest.approx(math.hypot(math.sqrt(rho) * s_ln, s_f), rel=1e-12)
    assert math.hypot(f.sigma_range_white, f.range_m * f.range_bias_sigma) == pytest.approx(
        f.sigma_range, rel=1e-12)
    assert f.sigma_range_white == pytest.approx(f.range_m * math.sqrt(1 - rho) * s_ln, rel=1e-9)
    # the white part's fast component: √(fast fraction)·σ_ln with the model's time constant,
    # inside the white σ
    assert f.range_fast_sigma == pytest.approx(math.sqrt(MODEL.fast_fraction[0]) * s_ln,
                                               rel=1e-12)
    assert f.range_fast_tau == MODEL.fast_time[0]
    assert f.range_m * f.range_fast_sigma <= f.sigma_range_white
    # rounded fractions that add up to more than 1 keep the fast part inside the white σ
    import dataclasses

    from pipeline.pids import PolarMeasurement

    over = dataclasses.replace(MODEL, correlated_fraction=(0.95, 0.6), fast_fraction=(0.06, 0.3),
                               fast_time=(0.05, 0.3))
    g = vd_features(det, frame, K, gimbal_rotation(0.3, 0.0, 0.0), over)
    assert g.range_fast_sigma == pytest.approx(math.sqrt(0.05) * s_ln, rel=1e-12)
    PolarMeasurement(g.range_m, g.azimuth, g.elevation, g.sigma_range_white, 1e-3, 1e-3,
                     range_fast_sigma=g.range_fast_sigma, range_fast_tau=g.range_fast_tau)


def test_bearing_error_splits_into_calibration_and_white_parts_that_add_up():
    """The bearing's correlated part is the gimbal calibration σ (yaw over cos φ for the
    azimuth, pitch for the elevation); white² + correlated² is the total σ² of each angle."""
    frame = np.full((480, 640, 3), 128, np.uint8)
    det = Detection(_box_around(K[:2, 2], 20.0), 0.9, 0)
    f = vd_features(det, frame, K, gimbal_rotation(0.3, 0.4, 0.0), MODEL)
    s = CalibrationSigma()
    ba, be = f.angle_bias_sigma
    assert ba == pytest.approx(math.radians(s.gimbal_yaw_deg) / math.cos(f.elevation), rel=1e-12)
    assert be == pytest.approx(math.radians(s.gimbal_pitch_deg), rel=1e-12)
    wa, we = f.sigma_angles_white
    assert math.hypot(wa, ba) == pytest.approx(f.sigma_azimuth, rel=1e-12)
    assert math.hypot(we, be) == pytest.approx(f.sigma_elevation, rel=1e-12)
    assert we == pytest.approx(MODEL.centre_px / K[0, 0], rel=1e-9)


def test_fit_centre_offset_recovers_a_known_metric_offset():
    """Angle errors drawn with σ² = a² + (σ_m/r)² (a = 1 mrad, σ_m = 4 / 8 cm per image axis) over
    3–80 m: the fit recovers σ_m within 10 % (20 000 samples per class: the estimate's relative
    spread is ≈ 3 %, measured over five seeds), and too few samples are refused."""
    from detectors.vd_features import fit_centre_offset

    rng = np.random.default_rng(3)
    rows = []
    for k, (sx, sy) in enumerate([(0.04, 0.08), (0.05, 0.03)]):
        r = rng.uniform(3.0, 80.0, 20000)
        e = rng.normal(size=(20000, 2)) * np.sqrt(1e-6 + (np.array([sx, sy]) / r[:, None]) ** 2)
        rows.append(np.c_[np.full(20000, k), r, e])
    fit = fit_centre_offset(np.vstack(rows))
    np.testing.assert_allclose(fit, [(0.04, 0.08), (0.05, 0.03)], rtol=0.1)
    with pytest.raises(DatasetError):
        fit_centre_offset(np.vstack(rows)[:5])
