"""Second-stage wing-type classifier: mirror symmetry of the prediction, features, files,
typed errors, and that training learns (no rendering: fast)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from detectors.errors import ModelConfigError, WeightsError
from detectors.range_head import N_GEOM, CropConfig, box_geometry, flip_features
from detectors.range_train import BoxNoise, CropSet
from detectors.synth import gimbal_rotation
from detectors.wing_head import (
    N_APPEARANCE_GEOM,
    WingConfig,
    WingHead,
    WingNet,
    appearance_features,
)
from detectors.wing_train import WingTrainConfig, train_wing
from testbed.camera import CameraIntrinsics

K = CameraIntrinsics().K
R_LEVEL = gimbal_rotation(0.3, 0.1, 0.0)
SMALL = WingConfig(widths=(8, 8, 12, 12), hidden=16, crop=CropConfig(size=32))


def _head(seed: int = 0) -> WingHead:
    torch.manual_seed(seed)
    return WingHead(WingNet(SMALL))


def test_prediction_is_the_same_for_a_crop_and_its_mirror(rng):
    """Test-time flip averages the logits of the crop and of its mirror (with the mirrored
    geometry), so a mirrored input must give the same probabilities: an untrained network is
    not symmetric by itself, which makes this a test of the averaging."""
    head = _head()
    crops = rng.integers(0, 256, (5, 32, 32, 3), dtype=np.uint8)
    f = rng.normal(0, 1, (5, N_GEOM)).astype(np.float32)
    p = head.probabilities(crops, appearance_features(f))
    q = head.probabilities(crops[:, :, ::-1], appearance_features(flip_features(f)))
    np.testing.assert_allclose(p, q, atol=1e-6)
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-6)
    with torch.inference_mode():  # and the network alone is not (the test can fail)
        from detectors.range_head import to_batch

        a = head.net(*to_batch(crops, appearance_features(f)))
        b = head.net(*to_batch(crops[:, :, ::-1], appearance_features(flip_features(f))))
    assert not torch.allclose(a, b, atol=1e-4)


def test_flip_features_is_the_geometry_of_the_mirrored_scene(rng):
    """Oracle: the mirror image of the scene. Mirroring x about the principal point maps the box
    to [2cx − x2, y1, 2cx − x1, y2] and the camera frame by M = diag(−1, 1, 1), so its attitude
    becomes R·M; ``box_geometry`` of that scene must equal ``flip_features`` of the original
    (the crop flip of training and test-time averaging relies on it)."""
    cx, M = K[0, 2], np.diag([-1.0, 1.0, 1.0])
    for _ in range(20):
        R = gimbal_rotation(rng.uniform(-0.6, 0.6), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3))
        x1, y1 = rng.uniform(20, 560), rng.uniform(20, 400)
        box = np.array([x1, y1, x1 + rng.uniform(3, 60), y1 + rng.uniform(3, 60)])
        mirrored = np.array([2 * cx - box[2], box[1], 2 * cx - box[0], box[3]])
        f = box_geometry(box, 1, K, R, (480, 640)).features
        fm = box_geometry(mirrored, 1, K, R @ M, (480, 640)).features
        np.testing.assert_allclose(flip_features(f), fm, atol=1e-5)
        assert not np.allclose(f, fm, atol=1e-5)  # the mirror does change the geometry


def test_appearance_features_drop_the_detector_class():
    g0 = box_geometry(np.array([100.0, 100, 140, 130]), 0, K, R_LEVEL, (480, 640))
    g1 = box_geometry(np.array([100.0, 100, 140, 130]), 1, K, R_LEVEL, (480, 640))
    assert not np.array_equal(g0.features, g1.features)
    np.testing.assert_array_equal(appearance_features(g0.features),
                                  appearance_features(g1.features))
    assert appearance_features(g0.features).shape == (N_APPEARANCE_GEOM,)


def test_save_load_roundtrip_and_typed_errors(tmp_path, rng):
    head = _head(3)
    head.info = {"note": "roundtrip"}
    path = head.save(tmp_path / "w.pt")
    back = WingHead.load(path)
    crops = rng.integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    f = rng.normal(0, 1, (3, N_APPEARANCE_GEOM)).astype(np.float32)
    np.testing.assert_array_equal(head.probabilities(crops, f), back.probabilities(crops, f))
    assert back.info == {"note": "roundtrip"}
    with pytest.raises(WeightsError):
        WingHead.load(tmp_path / "missing.pt")
    torch.save({"format": "something-else"}, tmp_path / "bad.pt")
    with pytest.raises(WeightsError):
        WingHead.load(tmp_path / "bad.pt")
    with pytest.raises(ModelConfigError):
        WingConfig(widths=())
    with pytest.raises(ModelConfigError):
        WingTrainConfig(epochs=0)


def _toy_set(rng, n: int) -> CropSet:
    """Crops whose class is visible: class 0 bright bodies, class 1 dark, on grey; geometry of
    a box centred in a 640 × 480 frame (the crop builders are bypassed: make_inputs warps each
    super crop around ``box``)."""
    s = 2 * SMALL.crop.size
    cls = rng.integers(0, 2, n)
    sup = np.full((n, s, s, 3), 114, np.uint8)
    for i in range(n):
        v = 200 if cls[i] == 0 else 20
        r = int(rng.integers(6, 14))
        sup[i, s // 2 - r: s // 2 + r, s // 2 - r: s // 2 + r] = v
    box = np.array([300.0, 220, 340, 260])
    from detectors.range_head import super_crop

    frame = np.full((480, 640, 3), 114, np.uint8)
    g = box_geometry(box, 0, K, R_LEVEL, (480, 640))
    _, Hs = super_crop(frame, K, g, SMALL.crop)
    return CropSet(sup, np.broadcast_to(Hs, (n, 3, 3)).copy(), np.broadcast_to(K, (n, 3, 3)).copy(),
                   np.broadcast_to(R_LEVEL, (n, 3, 3)).copy(), np.tile([480, 640], (n, 1)),
                   np.tile(box, (n, 1)), cls.copy(), cls.copy(), np.full(n, 10.0),
                   np.ones(n, bool))


def test_training_learns_a_visible_class(rng):
    """A class that the crop shows plainly (bright vs dark body) is learned within a few
    epochs: validation accuracy ≥ 0.95 where chance is 0.5, and the loss falls."""
    noise = BoxNoise(rng.normal(0, 0.02, (50, 4)), np.full(50, np.log(40.0)), np.eye(2) * 25)
    train, val = _toy_set(rng, 256), _toy_set(rng, 64)
    cfg = WingTrainConfig(epochs=10, batch_size=32, warmup_steps=4, net=SMALL)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _, hist = train_wing(train, val, noise, cfg, seed=0, progress=False)
    finally:
        torch.set_num_threads(threads)
    assert hist[-1]["val_accuracy"] >= 0.95
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]


def test_with_classes_single_and_multi_label_hand_case():
    """Two boxes, P(class) from a head. Single label: argmax, scores kept. Multi-label: each box
    once per class at score·P(c), dropped under the AP threshold. With one quadrotor truth at box 0
    the AP50 of the two forms is worked by hand: single label puts box 0 in the wrong class (quad
    AP 0: only box 1, a false positive); multi-label ranks box 1 (0.4975, FP) before box 0's
    quad entry (0.24, TP), so precision 1/2 at recall 1 (AP 0.5). The hexacopter has no truth and
    is left out of the mean."""
    from detectors.evaluate import with_classes
    from detectors.yolo.metrics import ImageDetections, ImageTruth, evaluate_ap

    boxes = np.array([[10, 10, 50, 40], [200, 100, 260, 150]], float)
    dets = [ImageDetections(boxes, np.array([0.8, 0.5]), np.array([0, 1]))]
    probs = [np.array([[0.3, 0.7], [0.995, 0.005]])]
    single = with_classes(dets, probs)[0]
    assert single.classes.tolist() == [1, 0] and single.scores.tolist() == [0.8, 0.5]
    multi = with_classes(dets, probs, multi_label=True)[0]
    got = sorted(zip(multi.scores.round(6).tolist(), multi.classes.tolist(), strict=True))
    assert got == [(0.24, 0), (0.4975, 0), (0.56, 1)]
    truth = [ImageTruth(boxes[:1], np.array([0]))]
    assert evaluate_ap([single], truth, 2)["ap50"] == 0.0
    assert evaluate_ap(with_classes(dets, probs, multi_label=True), truth, 2)["ap50"] == \
        pytest.approx(0.5)
