"""Detector core: model size and fusing, decoding, GIoU, SimOTA assignment, NMS, AP, overfitting."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from detectors.errors import BoxError, ModelConfigError
from detectors.yolo.assign import simota_assign
from detectors.yolo.boxes import aligned_iou_giou
from detectors.yolo.loss import detection_loss
from detectors.yolo.metrics import ImageDetections, ImageTruth, average_precision, evaluate_ap
from detectors.yolo.model import ModelConfig, YoloDetector, make_grids, num_parameters
from detectors.yolo.postprocess import NMSConfig, decode_boxes, nms, postprocess


def test_model_size_output_shape_and_fused_equivalence():
    torch.manual_seed(0)
    m = YoloDetector()
    assert num_parameters(m) <= 1_500_000  # a Nano-sized detector: at most 1.5 M parameters
    x = torch.rand(2, 3, 96, 128)
    with torch.no_grad():
        m.train()
        m(x)  # move BN running stats away from (0, 1) so fusing is not trivially exact
        m.eval()
        ref = m(x)
        fused = m.fuse()(x)
    n = sum((96 // s) * (128 // s) for s in (8, 16, 32))
    assert ref.shape == (2, n, 5 + 2)
    # folding BN is exact algebra; float32 rounding over ~30 layers stays far below 1e-3
    assert torch.allclose(ref, fused, atol=1e-3, rtol=1e-3)
    with pytest.raises(ModelConfigError):
        m(torch.rand(1, 3, 100, 128))
    with pytest.raises(ModelConfigError):
        ModelConfig(width=0)


def test_width_multiplier_scales_the_model():
    small = num_parameters(YoloDetector(ModelConfig(width=0.125)))
    big = num_parameters(YoloDetector(ModelConfig(width=0.25)))
    assert big > 2 * small  # conv weights grow with width² (the head is fixed by head_width)


def test_decode_matches_hand_formula():
    grids = torch.tensor([[3.0, 2.0, 8.0], [1.0, 0.0, 32.0]])
    raw = torch.tensor(
        [[[0.5, 0.25, 0.0, np.log(2.0)], [0.0, 1.0, np.log(0.5), 0.0]]], dtype=torch.float32
    )
    b = decode_boxes(raw, grids)[0]
    # centre ((gx + dx)·s, (gy + dy)·s), size (e^tw·s, e^th·s)
    assert torch.allclose(b[0], torch.tensor([28 - 4, 18 - 8, 28 + 4, 18 + 8.0]))
    assert torch.allclose(b[1], torch.tensor([32 - 8, 32 - 16, 32 + 8, 32 + 16.0]))


def test_giou_textbook_values():
    a = torch.tensor([[0.0, 0, 2, 2], [0, 0, 1, 1]])
    b = torch.tensor([[1.0, 1, 3, 3], [2, 0, 3, 1]])
    iou, giou = aligned_iou_giou(a, b)
    # pair 1: inter 1, union 7, hull 9 → IoU 1/7, GIoU 1/7 − 2/9; pair 2: disjoint, hull 3, union 2
    assert iou[0].item() == pytest.approx(1 / 7)
    assert giou[0].item() == pytest.approx(1 / 7 - 2 / 9)
    assert iou[1].item() == pytest.approx(0.0)
    assert giou[1].item() == pytest.approx(-1 / 3)


def test_simota_gives_every_truth_a_positive(rng):
    """Random scenes: tiny, large, touching and nested boxes; raw outputs of an untrained net."""
    torch.manual_seed(1)
    m = YoloDetector().eval()
    H, W = 128, 160
    grids = make_grids(H, W)
    with torch.no_grad():
        raw = m(torch.rand(1, 3, H, W))[0]
    boxes = decode_boxes(raw[None], grids)[0]
    for _ in range(40):
        g = int(rng.integers(1, 7))
        c = rng.uniform([0, 0], [W, H], (g, 2))
        wh = np.exp(rng.uniform(np.log(2), np.log(90), (g, 2)))
        if rng.random() < 0.3:  # two nearly coincident tiny targets
            c[-1] = c[0] + 1.0
            wh[-1] = wh[0] = 3.0
        gt = np.column_stack([c - wh / 2, c + wh / 2]).clip(0, [W, H, W, H])
        gt[:, 2:] = np.maximum(gt[:, 2:], gt[:, :2] + 1)
        cls = torch.from_numpy(rng.integers(0, 2, g))
        a = simota_assign(
            grids, boxes, raw[:, 4], raw[:, 5:], torch.tensor(gt, dtype=torch.float32), cls
        )
        counts = np.bincount(a.gt_index[a.fg].numpy(), minlength=g)
        assert (counts >= 1).all(), (gt, counts)
        assert (a.gt_index[~a.fg] == -1).all()


def _greedy_nms_oracle(boxes, scores, thr):
    """Textbook greedy NMS, written independently with python floats."""
    order = sorted(range(len(scores)), key=lambda i: -scores[i])
    keep = []
    for i in order:
        ok = True
        for j in keep:
            x1, y1 = max(boxes[i][0], boxes[j][0]), max(boxes[i][1], boxes[j][1])
            x2, y2 = min(boxes[i][2], boxes[j][2]), min(boxes[i][3], boxes[j][3])
            inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
            ai = (boxes[i][2] - boxes[i][0]) * (boxes[i][3] - boxes[i][1])
            aj = (boxes[j][2] - boxes[j][0]) * (boxes[j][3] - boxes[j][1])
            if inter / (ai + aj - inter) > thr:
                ok = False
                break
        if ok:
            keep.append(i)
    return keep


def test_nms_removes_duplicates_and_matches_greedy_oracle(rng):
    centres = np.array([[50, 50], [200, 80], [120, 300]], float)
    boxes, scores = [], []
    for c in centres:  # five jittered duplicates of each object
        for _ in range(5):
            cc = c + rng.normal(0, 1.0, 2)
            boxes.append([cc[0] - 20, cc[1] - 15, cc[0] + 20, cc[1] + 15])
            scores.append(rng.uniform(0.3, 1.0))
    boxes, scores = np.array(boxes), np.array(scores)
    keep = nms(boxes, scores, np.zeros(len(scores), int), NMSConfig(score_threshold=0.1))
    assert len(keep) == 3
    for k in range(3):  # the survivor of each cluster is its highest-scoring box
        assert (
            keep.tolist().count(int(np.argmax(np.where(np.arange(15) // 5 == k, scores, -1)))) == 1
        )
    # random overlapping boxes: same set as the oracle
    for _ in range(10):
        c = rng.uniform(0, 100, (30, 2))
        wh = rng.uniform(5, 40, (30, 2))
        b = np.column_stack([c, c + wh])
        s = rng.random(30)
        got = nms(b, s, np.zeros(30, int), NMSConfig(score_threshold=0.0, iou_threshold=0.45))
        assert sorted(got.tolist()) == sorted(_greedy_nms_oracle(b.tolist(), s.tolist(), 0.45))
    with pytest.raises(BoxError):
        nms(np.zeros((3, 3)), np.zeros(3), np.zeros(3))


def test_multi_label_postprocess_matches_per_class_oracle(rng):
    """YOLOv5's multi-label protocol: every (point, class) pair with σ(obj)·σ(cls) ≥ threshold
    is a candidate and NMS runs per class. Oracle: the hand decode formula and the textbook greedy
    NMS per class, in python floats."""
    grids = make_grids(64, 64)  # 84 points at strides 8/16/32
    sig = lambda x: 1.0 / (1.0 + np.exp(-x))  # noqa: E731
    for _ in range(5):
        raw = np.concatenate([rng.normal(0, 0.4, (84, 2)), rng.normal(0.5, 0.3, (84, 2)),
                              rng.normal(0, 1.5, (84, 3))], axis=1)
        g = grids.numpy().astype(float)
        cx, cy = (raw[:, 0] + g[:, 0]) * g[:, 2], (raw[:, 1] + g[:, 1]) * g[:, 2]
        w, h = np.exp(raw[:, 2]) * g[:, 2], np.exp(raw[:, 3]) * g[:, 2]
        boxes = np.column_stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
        expect = set()
        for c in range(2):
            joint = sig(raw[:, 4]) * sig(raw[:, 5 + c])
            idx = np.flatnonzero(joint >= 0.2)
            for k in _greedy_nms_oracle(boxes[idx].tolist(), joint[idx].tolist(), 0.5):
                expect.add((int(idx[k]), c))
        cfg = NMSConfig(score_threshold=0.2, class_agnostic=False, multi_label=True,
                        max_detections=200)
        b, sc, cl = postprocess(torch.tensor(raw[None], dtype=torch.float32), grids, cfg)[0]
        got = set()
        for bb, ss, cc in zip(b, sc, cl, strict=True):
            i = int(np.argmin(np.abs(boxes - bb).sum(1)))
            assert np.allclose(boxes[i], bb, atol=1e-3)
            assert ss == pytest.approx(sig(raw[i, 4]) * sig(raw[i, 5 + cc]), rel=1e-5)
            got.add((i, int(cc)))
        assert got == expect and len(got) == len(b)
        assert any(sum(1 for i2, _ in got if i2 == i) == 2 for i, _ in got)  # a box, two labels
    with pytest.raises(BoxError, match="class_agnostic"):
        NMSConfig(multi_label=True)


def test_ap_hand_computed_case():
    """2 truths, detections TP (0.9), FP (0.8), TP (0.7): precision 1, 1/2, 2/3 at recall ½, ½, 1;
    monotone envelope 1, 2/3, 2/3; 101-point sampling: recall 0..0.50 (51 points) → 1,
    recall 0.51..1 (50 points) → 2/3. AP = (51 + 50·2/3) / 101."""
    t = ImageTruth(np.array([[0, 0, 10, 10], [20, 20, 30, 30.0]]), np.array([0, 0]))
    d = ImageDetections(
        np.array([[0, 0, 10, 10], [50, 50, 60, 60], [21, 21, 30, 30.0]]),
        np.array([0.9, 0.8, 0.7]),
        np.array([0, 0, 0]),
    )
    expected = (51 + 50 * 2 / 3) / 101
    assert average_precision([d], [t], 0, 0.5) == pytest.approx(expected)
    # at IoU 0.85 the third box (IoU 0.81) becomes a FP: recall stops at ½ → AP = 51/101
    assert average_precision([d], [t], 0, 0.85) == pytest.approx(51 / 101)
    # a detection on an ignored truth is neither TP nor FP: ignoring the truth the FP... (none)
    t_ign = ImageTruth(t.boxes.copy(), t.classes.copy(), np.array([False, True]))
    # required truth 0 found first with precision 1 → AP 1; the 0.7 box hits the ignored truth
    assert average_precision([d], [t_ign], 0, 0.5) == pytest.approx((101 * 1.0) / 101)
    r = evaluate_ap([d], [t], 2)
    assert r["per_class_ap50"][1] is None and r["ap50"] == pytest.approx(expected)


def test_ap_duplicate_detection_is_a_false_positive():
    t = ImageTruth(np.array([[0, 0, 10, 10.0]]), np.array([1]))
    d = ImageDetections(
        np.array([[0, 0, 10, 10], [0, 0, 10, 10.0]]), np.array([0.9, 0.8]), np.array([1, 1])
    )
    # first: TP (P=1, R=1); the duplicate only adds a FP after full recall: AP stays 1
    assert average_precision([d], [t], 1, 0.5) == pytest.approx(1.0)
    d2 = ImageDetections(d.boxes, np.array([0.8, 0.9]), np.array([1, 1]))
    assert average_precision([d2], [t], 1, 0.5) == pytest.approx(1.0)  # same boxes, same result
    d3 = ImageDetections(
        np.array([[40, 40, 50, 50], [0, 0, 10, 10.0]]), np.array([0.9, 0.8]), np.array([1, 1])
    )
    assert average_precision([d3], [t], 1, 0.5) == pytest.approx(0.5)  # FP first: P = ½ at R = 1


@pytest.mark.slow
def test_loss_decreases_on_tiny_overfit_set():
    torch.manual_seed(0)
    H, W = 64, 96
    x = torch.rand(2, 3, H, W) * 0.2 + 0.5
    x[0, :, 20:40, 30:60] = 0.05
    x[1, :, 40:50, 70:78] = 0.95
    t = [torch.tensor([[0, 30, 20, 60, 40.0]]), torch.tensor([[1, 70, 40, 78, 50.0]])]
    m = YoloDetector()
    g = make_grids(H, W)
    opt = torch.optim.AdamW(m.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        parts = detection_loss(m(x), g, t)
        opt.zero_grad()
        parts.total.backward()
        opt.step()
        losses.append(float(parts.total.detach()))
    # measured: ≈ 13 → ≈ 2–3 in 60 steps; require at least a 3× drop (mean of the last 10)
    assert np.mean(losses[-10:]) < np.mean(losses[:3]) / 3
    assert parts.num_fg >= 2  # every truth has a positive


def _brute_force_ap(dets, truths, cls, thr):
    """Independent re-derivation (no ignores): rank every detection of ``cls`` over all images,
    match each to the unmatched same-image truth of highest IoU ≥ thr, then at each of the 101
    recall levels take the best precision reached at that recall or beyond."""
    recs = sorted(
        (
            (float(d.scores[k]), i, k)
            for i, d in enumerate(dets)
            for k in range(len(d.scores))
            if d.classes[k] == cls
        ),
        key=lambda r: -r[0],
    )
    n_pos = sum(int((t.classes == cls).sum()) for t in truths)
    used = [set() for _ in truths]
    tp = []
    for _, i, k in recs:
        bx = dets[i].boxes[k]
        best, best_iou = None, thr
        for g in range(len(truths[i].classes)):
            if truths[i].classes[g] != cls or g in used[i]:
                continue
            gb = truths[i].boxes[g]
            iw = max(0.0, min(bx[2], gb[2]) - max(bx[0], gb[0]))
            ih = max(0.0, min(bx[3], gb[3]) - max(bx[1], gb[1]))
            inter = iw * ih
            u = (bx[2] - bx[0]) * (bx[3] - bx[1]) + (gb[2] - gb[0]) * (gb[3] - gb[1]) - inter
            if inter / u >= best_iou:
                best, best_iou = g, inter / u
        if best is not None:
            used[i].add(best)
        tp.append(best is not None)
    pts = []
    c = 0
    for n, hit in enumerate(tp, 1):
        c += hit
        pts.append((c / n_pos, c / n))
    total = 0.0
    for r in np.linspace(0, 1, 101):
        total += max([p for rr, p in pts if rr >= r - 1e-12], default=0.0)
    return total / 101


def test_ap_matches_brute_force_on_random_scenes(rng):
    for _ in range(15):
        dets, truths = [], []
        for _ in range(int(rng.integers(1, 5))):
            g = int(rng.integers(0, 4))
            c = rng.uniform(20, 200, (g, 2))
            tb = np.column_stack([c - 10, c + 10])
            tc = rng.integers(0, 2, g)
            k = int(rng.integers(0, 6))
            src = rng.integers(0, max(g, 1), k)
            db = (tb[src] if g else rng.uniform(0, 200, (k, 4))) + rng.normal(0, 4, (k, 4))
            db[:, 2:] = np.maximum(db[:, 2:], db[:, :2] + 1)
            dets.append(ImageDetections(db, rng.random(k), rng.integers(0, 2, k)))
            truths.append(ImageTruth(tb, tc))
        for cls in (0, 1):
            if sum((t.classes == cls).sum() for t in truths) == 0:
                continue
            for thr in (0.5, 0.75):
                assert average_precision(dets, truths, cls, thr) == pytest.approx(
                    _brute_force_ap(dets, truths, cls, thr), abs=1e-12
                )


def test_ap_error_oracles_hand_case():
    """One frame: a quadrotor A and a hexacopter B. Detections: on A labelled hexacopter (0.9),
    two background boxes (hexacopter 0.95, quadrotor 0.8), on B hexacopter (0.7). Worked by hand
    (101-point AP, mean over the two classes):
    as is — quad {0.8 FP}: 0; hex {0.95 FP, 0.9 FP, 0.7 TP}: 1/3 → 0.167;
    classes fixed (A's box becomes quad) — quad {0.9 TP, 0.8 FP}: 1; hex {0.95 FP, 0.7 TP}:
    1/2 → 0.75; background removed — quad {}: 0; hex {0.9 FP, 0.7 TP}: 1/2 → 0.25;
    both — 1 and 1 → 1."""
    from detectors.evaluate import ap_error_oracles

    a, b, bg = [0, 0, 10, 10], [50, 50, 60, 60], [100, 100, 110, 110]
    truths = [ImageTruth(np.array([a, b], float), np.array([0, 1]))]
    dets = [ImageDetections(np.array([a, bg, bg, b], float), np.array([0.9, 0.95, 0.8, 0.7]),
                            np.array([1, 1, 0, 1]))]
    assert evaluate_ap(dets, truths, 2)["ap50"] == pytest.approx(1 / 6)
    got = ap_error_oracles(truths, truths, dets)
    assert got == pytest.approx({"classes": 0.75, "background": 0.25, "both": 1.0})
    # B out of the evaluated range (ignored): hexacopter has no required truth and leaves the
    # mean; quad with A's box re-classed: {0.9 TP, 0.8 FP} → 1
    near = [ImageTruth(truths[0].boxes, truths[0].classes, np.array([False, True]))]
    assert ap_error_oracles(truths, near, dets) == pytest.approx(
        {"classes": 1.0, "background": 0.0, "both": 1.0})


def test_ap_error_oracles_leave_true_positives_and_pin_the_thresholds():
    """Two overlapping truths, quad A and hex B (IoU 0.67). D (quad, 0.9) is A's true positive
    although its IoU with B (0.875) is higher than with A (0.765): the class fix must keep it
    (relabelling it would make it a duplicate of B). E (hex, 0.8) is B's. F (hex, 0.95) touches A
    at IoU 0.33: under the class cut (0.5) and over the background cut (0.1), so no fix touches
    it. G (quad, 0.97) touches A at IoU 0.03: background. By hand — as is: quad {G FP, D TP} ½,
    hex {F FP, E TP} ½ → 0.5; classes: unchanged → 0.5; background (G removed): quad 1 → 0.75;
    both 0.75."""
    from detectors.evaluate import ap_error_oracles
    from detectors.yolo.metrics import iou_matrix

    A, B = [0, 0, 30, 30], [0, 6, 30, 36]
    D, E, F, G = [0, 4, 30, 34], B, [15, 0, 45, 30], [28, 0, 58, 30]
    iou = iou_matrix(np.array([D, F, G], float), np.array([A, B], float))
    assert iou[0] == pytest.approx([0.765, 0.875], abs=1e-3)
    assert iou[1].max() == pytest.approx(1 / 3) and iou[2].max() < 0.05
    truths = [ImageTruth(np.array([A, B], float), np.array([0, 1]))]
    dets = [ImageDetections(np.array([D, E, F, G], float), np.array([0.9, 0.8, 0.95, 0.97]),
                            np.array([0, 1, 1, 0]))]
    assert evaluate_ap(dets, truths, 2)["ap50"] == pytest.approx(0.5)
    assert ap_error_oracles(truths, truths, dets) == pytest.approx(
        {"classes": 0.5, "background": 0.75, "both": 0.75})
    # a class error whose truth is already found is dropped, not relabelled into a duplicate:
    # quads A and C; A found (0.9), a hex box on A (0.8), C found (0.7). Dropped: quad AP 1;
    # relabelled: {TP, FP, TP} → (51 + 50·⅔)/101 ≈ 0.835
    C = [200, 200, 230, 230]
    two = [ImageTruth(np.array([A, C], float), np.array([0, 0]))]
    dup = [ImageDetections(np.array([A, A, C], float), np.array([0.9, 0.8, 0.7]),
                           np.array([0, 1, 0]))]
    assert ap_error_oracles(two, two, dup)["classes"] == pytest.approx(1.0)
