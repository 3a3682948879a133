"""Second stage (wing type, background, box refinement): mirror symmetry of the prediction,
box deltas, features, files, typed errors, the loss, rescoring, and that training learns (no
rendering: fast)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from detectors.errors import ModelConfigError, WeightsError
from detectors.range_head import N_GEOM, CropConfig, box_geometry, flip_features
from detectors.range_train import BoxNoise, CropSet
from detectors.wing_head import (
    BACKGROUND,
    DELTA_STD,
    N_APPEARANCE_GEOM,
    SecondLook,
    WingConfig,
    WingHead,
    WingNet,
    appearance_features,
    apply_deltas,
    encode_deltas,
    mirror_deltas,
)
from detectors.wing_train import WingTrainConfig, second_stage_loss, train_wing
from testbed.sensing.camera import CameraIntrinsics
from testbed.sensing.render import gimbal_rotation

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
    p = head.predict(crops, appearance_features(f))
    q = head.predict(crops[:, :, ::-1], appearance_features(flip_features(f)))
    np.testing.assert_allclose(p.p_class, q.p_class, atol=1e-6)
    np.testing.assert_allclose(p.p_multirotor, q.p_multirotor, atol=1e-6)
    np.testing.assert_allclose(p.deltas, mirror_deltas(q.deltas), atol=1e-6)  # Δx flips sign
    np.testing.assert_allclose(p.p_class.sum(axis=1), 1.0, atol=1e-6)
    assert np.all((p.p_multirotor > 0) & (p.p_multirotor < 1))
    assert not np.allclose(p.deltas[:, 0], 0.0, atol=1e-6)  # so the sign test means something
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
    a, b = head.predict(crops, f), back.predict(crops, f)
    np.testing.assert_array_equal(a.p_class, b.p_class)
    np.testing.assert_array_equal(a.deltas, b.deltas)
    assert back.info == {"note": "roundtrip"}
    bare = WingHead(WingNet(dataclasses.replace(SMALL, background=False, refine=False)))
    again = WingHead.load(bare.save(tmp_path / "bare.pt"))
    assert (again.cfg.background, again.cfg.refine) == (False, False)  # the outputs persist
    look = again.predict(crops, f)
    assert look.deltas is None and np.all(look.p_multirotor == 1.0)
    np.testing.assert_array_equal(look.boxes(np.array([[1.0, 2, 3, 4]])), [[1.0, 2, 3, 4]])
    with pytest.raises(WeightsError):
        WingHead.load(tmp_path / "missing.pt")
    torch.save({"format": "something-else"}, tmp_path / "bad.pt")
    with pytest.raises(WeightsError):
        WingHead.load(tmp_path / "bad.pt")
    v1 = torch.load(tmp_path / "bare.pt", weights_only=True)  # a file of the first format
    v1["format"] = "dpi-testbed-wing-head/1"
    del v1["background"], v1["refine"]
    torch.save(v1, tmp_path / "v1.pt")
    old = WingHead.load(tmp_path / "v1.pt")
    assert (old.cfg.background, old.cfg.refine) == (False, False)
    np.testing.assert_array_equal(old.predict(crops, f).p_class, look.p_class)
    from detectors.wing_head import WingEnsemble
    from detectors.wing_loader import load_wing

    assert isinstance(load_wing([path, tmp_path / "v1.pt"]), WingEnsemble)
    assert isinstance(load_wing([path]), WingHead) and load_wing(None) is None
    with pytest.raises(WeightsError):
        load_wing([path, tmp_path / "missing.pt"])
    with pytest.raises(ModelConfigError):
        WingConfig(widths=())
    with pytest.raises(ModelConfigError):
        WingTrainConfig(epochs=0)


def _toy_set(rng, n: int, shift: float = 0.0) -> CropSet:
    """Crops whose class is visible: class 0 a bright body, class 1 a dark one, filling the true
    box; a quarter are background (no body: grey with noise); geometry of a box centred in a
    640 × 480 frame (the crop builders are bypassed: the crop is warped from each super crop
    around ``box``). ``shift``: the given box is the true one moved by that share of its side
    in x and y (the refinement's task), else the true one."""
    from detectors.range_head import crop_homography, super_crop

    s = 2 * SMALL.crop.size
    cls = rng.integers(0, 2, n)
    cls[: n // 4] = -1
    truth = np.array([300.0, 220, 340, 260])
    frame = np.full((480, 640, 3), 114, np.uint8)
    g = box_geometry(truth, 0, K, R_LEVEL, (480, 640))
    _, Hs = super_crop(frame, K, g, SMALL.crop)
    corners = np.array([[truth[0], truth[1], 1], [truth[2], truth[3], 1]]) @ \
        crop_homography(K, g, s, SMALL.crop).T
    (x0, y0), (x1, y1) = np.rint(corners[:, :2] / corners[:, 2:]).astype(int)
    sup = rng.integers(100, 128, (n, s, s, 3)).astype(np.uint8)
    for i in range(n):
        if cls[i] >= 0:
            sup[i, y0:y1, x0:x1] = 200 if cls[i] == 0 else 20
    box = np.tile(truth + shift * 40.0 * np.array([1, 1, 1, 1]), (n, 1))
    return CropSet(sup, np.broadcast_to(Hs, (n, 3, 3)).copy(), np.broadcast_to(K, (n, 3, 3)).copy(),
                   np.broadcast_to(R_LEVEL, (n, 3, 3)).copy(), np.tile([480, 640], (n, 1)),
                   box, np.maximum(cls, 0), cls.copy(), np.where(cls >= 0, 10.0, np.nan),
                   cls >= 0, np.where(cls[:, None] >= 0, truth, np.nan))


@pytest.mark.slow
def test_training_learns_class_background_and_box(rng):
    """What the crop shows plainly is learned within a few epochs: the class (bright vs dark
    body; accuracy ≥ 0.95 where chance is 0.5), background (no body; ≥ 0.9 rejected where the
    head after one epoch rejects at most half, none in this run: three near-equal logits give
    P(multirotor) ≈ ⅔) and the box: validation boxes moved by 15 % of their
    side (IoU 34²/(2·40² − 34²) = 0.566 with the truth) come back to a median IoU ≥ 0.75.
    The losses fall."""
    noise = BoxNoise(rng.normal(0, 0.1, (50, 4)), np.full(50, np.log(40.0)), np.eye(2) * 25)
    train, val = _toy_set(rng, 384), _toy_set(rng, 96, shift=0.15)
    cfg = WingTrainConfig(epochs=12, batch_size=32, warmup_steps=4, net=SMALL)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _, hist = train_wing(train, val, noise, cfg, seed=0, progress=False)
    finally:
        torch.set_num_threads(threads)
    last = hist[-1]
    assert hist[0]["val_background_rejected"] <= 0.5, hist[0]
    assert last["val_accuracy"] >= 0.95, last
    assert last["val_background_rejected"] >= 0.9, last
    assert last["val_iou_median_detector"] == pytest.approx(34**2 / (2 * 40**2 - 34**2))
    assert last["val_iou_median_refined"] >= 0.75, last
    assert last["train_loss"] < hist[0]["train_loss"]
    assert last["train_box_loss"] < hist[0]["train_box_loss"]


def test_with_second_look_hand_cases():
    """Two boxes with P(class | multirotor) from a head.

    - Classes only (no verification, no refinement): argmax, scores kept; multi-label: each box
      once per class at score·P(c), dropped under the AP threshold. With one quadrotor truth at
      box 0 the AP50 of the two forms is worked by hand: single label puts box 0 in the wrong
      class (quad AP 0: only box 1, a false positive); multi-label ranks box 1 (0.4975, FP)
      before box 0's quad entry (0.24, TP), so precision 1/2 at recall 1 (AP 0.5). The
      hexacopter has no truth and is left out of the mean.
    - Verification: scores × P(multirotor)·P(best class).
    - Refinement: box 1 moved onto box 0 becomes its duplicate and the NMS after refinement
      drops it (class-agnostic), keeping the higher score."""
    from detectors.evaluate import with_second_look
    from detectors.yolo.metrics import ImageDetections, ImageTruth, evaluate_ap

    boxes = np.array([[10, 10, 50, 40], [200, 100, 260, 150]], float)
    dets = [ImageDetections(boxes, np.array([0.8, 0.5]), np.array([0, 1]))]
    p = np.array([[0.3, 0.7], [0.995, 0.005]])
    looks = [SecondLook(p, np.array([1.0, 0.5]), np.zeros((2, 4)))]
    single = with_second_look(dets, looks, verify=False, refine=False)[0]
    assert single.classes.tolist() == [1, 0] and single.scores.tolist() == [0.8, 0.5]
    multi = with_second_look(dets, looks, verify=False, refine=False, multi_label=True)[0]
    got = sorted(zip(multi.scores.round(6).tolist(), multi.classes.tolist(), strict=True))
    assert got == [(0.24, 0), (0.4975, 0), (0.56, 1)]
    truth = [ImageTruth(boxes[:1], np.array([0]))]
    assert evaluate_ap([single], truth, 2)["ap50"] == 0.0
    assert evaluate_ap([multi], truth, 2)["ap50"] == pytest.approx(0.5)
    verified = with_second_look(dets, looks, refine=False)[0]
    np.testing.assert_allclose(verified.scores, [0.8 * 0.7, 0.5 * 0.5 * 0.995])
    onto = encode_deltas(boxes[1:], boxes[:1] + 1.0)  # box 1 → (nearly) box 0
    looks = [SecondLook(p, np.ones(2), np.concatenate([np.zeros((1, 4)), onto]))]
    refined = with_second_look(dets, looks)[0]
    assert len(refined.scores) == 1 and refined.scores[0] == pytest.approx(0.8 * 0.7)
    np.testing.assert_allclose(refined.boxes, boxes[:1])
    kept = with_second_look(dets, looks, refine=False)[0]
    assert len(kept.scores) == 2  # without refinement both stay


def _boxes(rng, n):
    xy = rng.uniform(0, 600, (n, 2))
    return np.concatenate([xy, xy + rng.uniform(2, 80, (n, 2))], axis=1)


def test_box_deltas_invert_and_mirror(rng):
    """apply ∘ encode is the identity; a hand case (a box twice as wide, moved right by half its
    width); and the oracle of the mirrored scene: mirroring x (x → W − x) of both boxes gives
    the deltas of :func:`mirror_deltas` (only Δx changes sign), which the flip augmentation and
    test-time flip of the second stage rely on."""
    b, t = _boxes(rng, 50), _boxes(rng, 50)
    np.testing.assert_allclose(apply_deltas(b, encode_deltas(b, t)), t, atol=1e-9)
    np.testing.assert_allclose(encode_deltas([[0, 0, 10, 10]], [[0, 0, 20, 10]]),
                               [[0.5, 0.0, np.log(2.0), 0.0]], atol=1e-12)
    W = 640.0
    mx = lambda x: np.stack([W - x[:, 2], x[:, 1], W - x[:, 0], x[:, 3]], axis=1)  # noqa: E731
    np.testing.assert_allclose(encode_deltas(mx(b), mx(t)), mirror_deltas(encode_deltas(b, t)),
                               atol=1e-9)


def test_second_look_scores_boxes_and_clipping():
    """score·P(multirotor)·P(best class); refined boxes clipped to the frame, and a box the
    clipping would empty keeps the detector's."""
    look = SecondLook(np.array([[0.9, 0.1], [0.3, 0.7]]), np.array([0.5, 1.0]),
                      np.array([[0.5, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]), (100, 200))
    np.testing.assert_allclose(look.scores(np.array([0.8, 0.6])), [0.8 * 0.5 * 0.9, 0.6 * 0.7])
    got = look.boxes(np.array([[190.0, 10, 200, 20], [10, 10, 30, 30]]))
    np.testing.assert_allclose(got, [[195, 10, 200, 20], [10, 10, 30, 30]])
    off = SecondLook(look.p_class[:1], look.p_multirotor[:1], np.array([[3.0, 0, 0, 0]]),
                     (100, 200))
    np.testing.assert_allclose(off.boxes(np.array([[190.0, 10, 200, 20]])), [[190, 10, 200, 20]])


def test_second_stage_loss_uses_box_targets_of_targets_only():
    """Background rows (NaN deltas) add to the cross-entropy but not to the box loss; the box
    loss is the mean smooth-L1 of the normalised deltas (worked by hand: |z| ≥ β gives
    |z| − β/2)."""
    cfg = WingConfig()
    out = torch.zeros(2, cfg.n_outputs)
    y = np.array([0, BACKGROUND])
    d = np.array([[0.1, 0.2, 0.0, 0.4], [np.nan] * 4])
    ce, box = second_stage_loss(out, y, d, cfg)
    assert float(ce) == pytest.approx(np.log(3.0))  # uniform over quad, hex, background
    z = np.abs(d[0] / DELTA_STD)
    assert float(box) == pytest.approx(np.mean(np.where(z >= 1 / 9, z - 0.5 / 9,
                                                        0.5 * z**2 * 9)))
    ce0, box0 = second_stage_loss(out[1:], np.array([BACKGROUND]), d[1:], cfg)
    assert float(box0) == 0.0 and float(ce0) == pytest.approx(np.log(3.0))


def test_combine_looks_hand_case_and_one_head_ensemble(rng):
    """Geometric mean of P(class | multirotor): (0.9, 0.1) and (0.5, 0.5) give (√.45, √.05)
    normalised = (0.75, 0.25); P(multirotor) and the deltas are averaged over the heads that
    have them (a head without background reports ones and is left out). An ensemble of one head
    is that head; heads of different crops cannot be combined."""
    from detectors.wing_head import WingEnsemble, combine_looks

    a = SecondLook(np.array([[0.9, 0.1]]), np.array([0.6]), np.array([[0.1, 0.0, 0.0, 0.2]]))
    b = SecondLook(np.array([[0.5, 0.5]]), np.ones(1), None, verifies=False)
    c = SecondLook(np.array([[0.5, 0.5]]), np.array([0.2]), np.array([[0.3, 0.0, 0.0, 0.0]]))
    ab = combine_looks([a, b])
    np.testing.assert_allclose(ab.p_class, [[0.75, 0.25]])
    np.testing.assert_allclose(ab.p_multirotor, [0.6])
    np.testing.assert_allclose(ab.deltas, a.deltas)
    ac = combine_looks([a, c])
    np.testing.assert_allclose(ac.p_multirotor, [0.4])
    np.testing.assert_allclose(ac.deltas, [[0.2, 0.0, 0.0, 0.1]])
    head = _head(5)
    crops = rng.integers(0, 256, (4, 32, 32, 3), dtype=np.uint8)
    f = rng.normal(0, 1, (4, N_APPEARANCE_GEOM)).astype(np.float32)
    one, own = WingEnsemble([head]).predict(crops, f), head.predict(crops, f)
    np.testing.assert_allclose(one.p_class, own.p_class, atol=1e-12)
    np.testing.assert_allclose(one.deltas, own.deltas, atol=1e-12)
    other = WingHead(WingNet(dataclasses.replace(SMALL, crop=CropConfig(size=48))))
    with pytest.raises(ModelConfigError):
        WingEnsemble([head, other])
    with pytest.raises(ModelConfigError):
        WingEnsemble([])


def test_epoch_pool_repeats_only_the_hard_targets(rng):
    """``hard_repeat`` k: a target that is not clean (truncated or < 95 % visible) is drawn k
    times per epoch, a clean target and a background sample once; k = 1 is the plain
    permutation of every sample (the recipe before the option, bit for bit)."""
    from detectors.wing_train import epoch_pool

    cs = _toy_set(rng, 40)
    hard = np.flatnonzero(cs.true_cls >= 0)[::3]
    cs.clean[hard] = False
    cs.clean[: 10] = False  # background rows (the first quarter): their flag must not count
    np.testing.assert_array_equal(epoch_pool(cs, 1), np.arange(40))
    counts = np.bincount(epoch_pool(cs, 3), minlength=40)
    want = np.ones(40, int)
    want[hard] = 3
    np.testing.assert_array_equal(counts, want)
    for bad in (0, 2.0, True):
        with pytest.raises(ModelConfigError, match="hard_repeat"):
            WingTrainConfig(hard_repeat=bad)
    old = WingTrainConfig.classes_only()  # the earlier classifier's recipe, unchanged
    assert (old.epochs, old.hard_repeat, old.tail) == (48, 1, None)


def test_one_batch_predict_equals_separate_crop_and_mirror_calls(rng):
    """``predict`` runs the crops and their mirrors in one batch and splits it in half. Oracle:
    two separate network calls (crops; mirrored crops with mirrored geometry), combined by
    hand: logits averaged, softmax, the mirror's Δx sign-flipped. Swapped halves would flip
    the sign of every Δx (and the mirror-symmetry test above cannot see that). Batches of 1
    and 3; float32 round-off of different batch sizes only (measured < 1e-7)."""
    from detectors.range_head import to_batch

    head = _head(3)
    for b in (1, 3):
        crops = rng.integers(0, 256, (b, 32, 32, 3), dtype=np.uint8)
        f = rng.normal(0, 1, (b, N_GEOM)).astype(np.float32)
        with torch.inference_mode():
            a = head.net(*to_batch(crops, appearance_features(f))).numpy().astype(float)
            m = head.net(*to_batch(crops[:, :, ::-1],
                                   appearance_features(flip_features(f)))).numpy()
        n = head.cfg.n_logits
        z = 0.5 * (a[:, :n] + m[:, :n])
        p = np.exp(z - z.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        want_d = 0.5 * (a[:, n:] + mirror_deltas(m[:, n:])) * DELTA_STD
        got = head.predict(crops, appearance_features(f))
        np.testing.assert_allclose(got.p_class, p[:, :2] / p[:, :2].sum(axis=1, keepdims=True),
                                   atol=1e-6)
        np.testing.assert_allclose(got.p_multirotor, p[:, :2].sum(axis=1), atol=1e-6)
        np.testing.assert_allclose(got.deltas, want_d, atol=1e-6)
        assert np.abs(want_d[:, 0]).min() > 1e-5  # Δx ≠ 0, so a swap would show


def test_predict_checks_the_input_shapes(rng):
    head = _head()
    f = np.zeros((2, N_GEOM - 2), np.float32)
    with pytest.raises(ModelConfigError, match="crops must be"):
        head.predict(np.zeros((2, 48, 48, 3), np.uint8), f)  # the head's crops are 32 px
    with pytest.raises(ModelConfigError, match="crops must be"):
        head.predict(np.zeros((2, 32, 32, 3), np.uint8), f[:1])
