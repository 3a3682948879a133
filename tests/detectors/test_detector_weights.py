"""The shipped weights on frames rendered here, the inference API, and the CLI end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from detectors.dataset import DetectionDataset, write_dataset
from detectors.errors import ImageError, WeightsError
from detectors.evaluate import evaluate, evaluate_detections
from detectors.yolo.infer import DEFAULT_WEIGHTS, Detection, UavDetector, load_weights
from detectors.yolo.model import num_parameters
from testbed.cli import main

TEST_SEED = 4242  # not a training (101), validation (202) or evaluation (909) seed


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    folder = tmp_path_factory.mktemp("det") / "ds"
    write_dataset(folder, 48, TEST_SEED, progress=False)
    return DetectionDataset(folder)


def test_shipped_weights_fit_the_budget():
    assert DEFAULT_WEIGHTS.exists()
    assert DEFAULT_WEIGHTS.stat().st_size <= 10 * 1024 * 1024
    assert num_parameters(load_weights()) <= 1_500_000


@pytest.mark.slow
def test_shipped_weights_reach_ap50_on_fresh_frames(small_set):
    """48 fresh frames (≈ 45 required targets at 3–80 m). On 800 held-out frames (MODEL_CARD.md)
    the shipped weights reach AP50 0.908 at 3–40 m (class-agnostic 0.957) and 0.946 wing-type
    accuracy — the class-aware figure is *below* the 0.95 target, which is reported as
    missed. The small-set floor (AP50 ≥ 0.9) is asserted on detection
    (class-agnostic AP50 at 3–40 m); class-aware AP50 and the wing type guard regressions. 48
    frames have a sampling spread of about ±0.06 in AP and ±0.05 in accuracy (binomial, ≈ 45
    true positives), so those bounds sit ≈ 2σ under the held-out values."""
    metrics, matches = evaluate(UavDetector.load(), small_set, progress=False)
    assert metrics["truths_required"] >= 30
    assert metrics["ap50_agnostic_3_40m"] >= 0.9, metrics
    assert metrics["ap50_3_40m"] >= 0.8, metrics
    assert metrics["ap50"] >= 0.7, metrics
    tp = [m for m in matches if m.matched and not m.ignore]
    assert sum(m.det_class == m.class_id for m in tp) / len(tp) >= 0.84
    # the visibility bins partition the required truths: counts, recall and class accuracy
    # recombine to the overall figures, and every truth lands in the bin of its annotation
    bins = metrics["by_visibility"]
    assert sum(b["n"] for b in bins) == metrics["truths_required"]
    assert sum(b["n_tp"] for b in bins) == len(tp)
    assert sum(b["class_accuracy"] * b["n_tp"] for b in bins if b["n_tp"]) == pytest.approx(
        metrics["class_accuracy"] * len(tp))
    vis = np.array([a.visible_fraction for anns in small_set.annotations for a in anns
                    if not a.ignore])  # float32 renders put some just above 1
    counts = np.bincount(np.digitize(vis, [0.5, 0.75, 0.95]), minlength=4)
    assert [b["n"] for b in bins] == counts.tolist()


@pytest.mark.slow
def test_multi_label_detections_and_the_detectors_settings(small_set):
    """``detections_for_ap(..., multi_label=True)``: per-class NMS (no two boxes of one class
    overlap above the NMS IoU); each frame's best single-label detection is there with its class
    and score (it is the highest (point, class) candidate of all, so no NMS removes it); some
    box carries both classes; and the detector's own settings are back afterwards."""
    from detectors.evaluate import detections_for_ap
    from detectors.yolo.metrics import iou_matrix

    det = UavDetector.load()
    own = det.nms
    sub = DetectionDataset(small_set.folder)
    single = detections_for_ap(det, sub, progress=False)
    multi = detections_for_ap(det, sub, progress=False, multi_label=True)
    assert det.nms == own
    n_two = 0
    for s1, m1 in zip(single, multi, strict=True):
        for c in (0, 1):
            b = m1.boxes[m1.classes == c]
            iou = iou_matrix(b, b) - np.eye(len(b))
            assert (iou <= own.iou_threshold + 1e-9).all()
        if len(s1.scores):
            top = int(np.argmax(s1.scores))
            same = ((np.abs(m1.boxes - s1.boxes[top]).max(axis=1) < 1e-6)
                    & (m1.classes == s1.classes[top]))
            assert np.isclose(m1.scores[same], s1.scores[top]).any()
        n_two += sum(((np.abs(m1.boxes - bb).max(axis=1) < 1e-6).sum() == 2) for bb in m1.boxes)
    assert n_two > 0  # some box carries both classes


@pytest.mark.slow
def test_detect_api_and_input_errors(small_set, tmp_path):
    det = UavDetector.load()
    k = next(k for k in range(len(small_set)) if len(small_set.annotations[k]))
    out = det.detect(small_set.image(k))
    assert all(isinstance(d, Detection) for d in out)
    assert all(0 <= d.score <= 1 and d.box[2] > d.box[0] for d in out)
    assert [d.score for d in out] == sorted((d.score for d in out), reverse=True)
    odd = small_set.image(k)[:470, :630]  # not a multiple of 32: padded, boxes still in frame
    for d in det.detect(odd):
        assert 0 <= d.box[0] < d.box[2] <= 630 and 0 <= d.box[1] < d.box[3] <= 470
    with pytest.raises(ImageError):
        det.detect(np.zeros((480, 640), np.uint8))
    with pytest.raises(ImageError):
        det.detect(np.zeros((480, 640, 3), np.float32))
    with pytest.raises(WeightsError):
        load_weights(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"format": "something else"}, bad)
    with pytest.raises(WeightsError):
        load_weights(bad)


@pytest.mark.slow
def test_cli_train_resume_and_eval(tmp_path, capsys):
    run = tmp_path / "run"
    args = ["detector", "train", "--out", str(run), "--epochs", "1", "--train-frames", "32",
            "--val-frames", "8"]
    assert main(args) == 0
    hist = (run / "history.csv").read_text().splitlines()
    assert len(hist) == 2 and (run / "curves.png").exists() and (run / "weights.pt").exists()
    assert main([*args[:5], "2", *args[6:], "--resume"]) == 0  # one more epoch from the checkpoint
    assert len((run / "history.csv").read_text().splitlines()) == 3
    ev = tmp_path / "eval"
    assert main(["detector", "eval", "--out", str(ev), "--frames", "12", "--seed", "4243"]) == 0
    doc = json.loads((ev / "detector_eval.json").read_text())
    for key in ("ap50", "ap50_95", "per_class_ap50", "recall_by_range", "class_accuracy",
                "by_visibility", "ap50_3_40m_multilabel", "ap50_3_40m_oracle",
                "vd_errors_perfect_calibration",
                "vd_errors_with_calibration_error"):
        assert key in doc
    assert [b["range_m"] for b in doc["recall_by_range"]] == [[3, 10], [10, 20], [20, 40], [40, 80]]
    assert {"class_accuracy", "ap50_3_40m", "ap50_3_40m_multilabel", "by_visibility",
            "ap50_3_40m_oracle", "recall_by_range", "false_positives_per_frame",
            "file"} <= set(doc["wing_head"])  # the shipped second stage
    assert set(doc["wing_head"]["ap50_3_40m_by_step"]) == {
        "classes", "classes_verified", "classes_verified_refined"}
    assert doc["wing_head"]["ap50_3_40m_by_step"]["classes_verified_refined"] == \
        doc["wing_head"]["ap50_3_40m"]  # the last step is the whole stage
    assert set(doc["ap50_3_40m_oracle"]) == {"classes", "background", "both"}
    assert (ev / "recall_vs_range.png").exists()
    assert main(["detector", "eval", "--out", str(ev), "--frames", "5", "--seed", "101"]) == 2
    assert "training/validation seed" in capsys.readouterr().err


@pytest.mark.slow
def test_shipped_second_stage_on_fresh_frames(small_set):
    """The shipped second stage (``wing_head.pt``, MODEL_CARD) on the same 48 fresh frames,
    against the detector alone on them:

    - wing type on the detector's own true positives (boxes and scores kept): 0.981 on the
      800 held-out frames; with ≈ 42 true positives here the binomial σ is
      √(0.981·0.019/42) ≈ 0.021, so the bound 0.90 is ≈ 3.9σ under it;
    - false alarms at the operating score: no more than the detector's (held-out 0.035 vs
      0.184 per frame);
    - refined boxes: over the truths both find, the mean IoU gain is ≥ 0.02 (validation: the
      median IoU of matched boxes 0.845 → 0.896; per-truth gains spread ≈ 0.06, so with ≈ 40
      pairs the standard error is ≈ 0.01 and the bound sits ≈ 2–3σ under 0.04–0.05);
    - the files' budget."""
    from detectors.evaluate import detections_for_ap, second_looks, with_second_look
    from detectors.wing_head import SHIPPED_WING_HEADS, WingHead
    from detectors.wing_loader import load_wing
    from detectors.yolo.metrics import iou_matrix

    assert all(p.stat().st_size <= 2 * 1024 * 1024 for p in SHIPPED_WING_HEADS)
    det, head = UavDetector.load(), load_wing("auto")
    assert isinstance(head, WingHead) and head.refines and head.verifies
    assert head.n_parameters() <= 1_000_000
    dets = detections_for_ap(det, small_set, progress=False)
    classes = with_second_look(dets, second_looks(small_set, dets, head, progress=False),
                               verify=False, refine=False)
    _, m_cls = evaluate_detections(small_set, classes, 0.3)
    tp = [m for m in m_cls if m.matched and not m.ignore]
    assert len(tp) >= 30
    assert sum(m.det_class == m.class_id for m in tp) / len(tp) >= 0.90
    alone, m_det = evaluate(det, small_set, progress=False)
    both, m_two = evaluate(det, small_set, progress=False, wing=head)
    assert both["false_positives_per_frame"] <= alone["false_positives_per_frame"]
    a = {(m.image, m.truth): m.det_box for m in m_det if m.matched and not m.ignore}
    b = {(m.image, m.truth): m.det_box for m in m_two if m.matched and not m.ignore}
    gain = [iou_matrix(np.asarray(b[k])[None], small_set.annotations[k[0]][k[1]].box[None])[0, 0]
            - iou_matrix(np.asarray(a[k])[None], small_set.annotations[k[0]][k[1]].box[None])[0, 0]
            for k in a.keys() & b.keys()]
    assert len(gain) >= 30 and np.mean(gain) >= 0.02, np.mean(gain)


@pytest.mark.slow
def test_vd_features_take_the_wing_heads_class(small_set):
    """Given a detection with the wrong class, ``vd_features(..., wing=head)`` reports the
    shipped second stage's class (and with it the span for the range) for clean targets at
    3–20 m, where it is right on every held-out target (MODEL_CARD.md); without it the wrong
    class stays. The box it reports is the refined one, still on the target (IoU ≥ 0.5 with the
    truth box it started from), and its P(multirotor) is high."""
    from detectors.vd_features import RangeModel, vd_features
    from detectors.wing_loader import load_wing
    from detectors.yolo.metrics import iou_matrix

    head, model = load_wing("auto"), RangeModel.load()
    n = 0
    for k in range(len(small_set)):
        frame = small_set.image(k)
        K, R, _ = small_set.camera(k)
        for a in small_set.annotations[k]:
            if a.ignore or a.visible_fraction < 0.95 or not 3 <= a.range_m < 20:
                continue
            b = a.box
            if b[0] <= 1 or b[1] <= 1 or b[2] >= frame.shape[1] - 2 or b[3] >= frame.shape[0] - 2:
                continue
            wrong = Detection(tuple(float(x) for x in b), 0.9, 1 - a.class_id)
            assert vd_features(wrong, frame, K, R, model).class_id == 1 - a.class_id
            got = vd_features(wrong, frame, K, R, model, wing=head)
            assert got.class_id == a.class_id, (k, a.range_m)
            assert iou_matrix(np.array(got.box)[None], b[None])[0, 0] >= 0.5
            assert got.p_multirotor >= 0.5
            n += 1
    assert n >= 5


@pytest.mark.slow
def test_background_items_are_distractors_and_false_alarms(small_set):
    """The second stage's background samples on the 48 fresh frames: every distractor body the
    labels list (visible ≥ 0.25, sides ≥ 2 px) that overlaps no truth (IoU < 0.1) is one, and
    every other one is a detection of the shipped detector that overlaps no truth (ignored ones
    included) and none of those bodies (IoU < 0.1); the crops built from them carry no target
    (class −1, NaN range and box)."""
    from detectors.range_head import HeadConfig
    from detectors.range_train import background_items, build_crop_set
    from detectors.yolo.metrics import iou_matrix

    det = UavDetector.load()
    own = det.nms
    items = background_items(small_set, det, progress=False)
    assert det.nms == own  # its NMS settings are restored
    def clear(k, box):  # overlaps no truth of its frame (IoU < 0.1)
        t = [a.box for a in small_set.annotations[k]]
        return not t or iou_matrix(np.asarray(box, float)[None], np.array(t)).max() < 0.1

    bodies = {(k, tuple(np.round(d["box"], 6))) for k in range(len(small_set))
              for d in small_set.images[k]["distractors"] if d["visible_fraction"] >= 0.25
              and min(d["box"][2] - d["box"][0], d["box"][3] - d["box"][1]) >= 2
              and clear(k, d["box"])}
    assert bodies, "the fixture has distractor bodies (30 % of frames)"
    got = {(k, tuple(np.round(b, 6))) for k, g, b, _ in items}
    assert bodies <= got and all(g == -1 for _, g, _, _ in items)
    n_alarms = 0
    for k, _, b, _ in items:
        if (k, tuple(np.round(b, 6))) in bodies:
            continue
        n_alarms += 1
        known = [a.box for a in small_set.annotations[k]] + [  # a body hidden < 0.25 is fair
            np.asarray(d["box"], float) for d in small_set.images[k]["distractors"]
            if d["visible_fraction"] >= 0.25]
        if known:
            assert iou_matrix(b[None], np.array(known)).max() < 0.1
    assert len(items) == len(bodies) + n_alarms
    cs = build_crop_set(small_set, items[:5], HeadConfig(), progress=False)
    assert np.all(cs.true_cls == -1) and np.all(np.isnan(cs.range_m))
    assert np.all(np.isnan(cs.target)) and not cs.clean.any()


@pytest.mark.slow
def test_two_stage_detector_matches_the_evaluated_second_stage(small_set):
    """``SecondStage.second_stage`` (the operating two-stage detector: the detector's output at
    the operating score looked at in one batch) gives, frame by frame, the boxes, scores and
    classes at ≥ 0.3 of the evaluated path (every detection down to 0.01 through
    :func:`detectors.evaluate.with_second_look`): rescoring only lowers a score and NMS is
    greedy from the top, so nothing under 0.3 can change what is above it. Its outputs are in
    the frame, highest score first; a box the clipping emptied is passed through, not an
    error."""
    from detectors.evaluate import detections_for_ap, second_looks, with_second_look
    from detectors.wing_loader import load_wing

    det, head = UavDetector.load(), load_wing("auto")
    dets = detections_for_ap(det, small_set, progress=False)
    full = with_second_look(dets, second_looks(small_set, dets, head, progress=False))
    n = 0
    for k in range(len(small_set)):
        frame = small_set.image(k)
        K, R, _ = small_set.camera(k)
        out = head.second_stage(frame, det.detect(frame), K, R)
        assert all(g.score >= 0.3 for g in out)
        s = [g.score for g in out]
        assert s == sorted(s, reverse=True)
        # float32 convolutions on batches of another size differ by up to ≈ 2e-4 relative
        # (measured), so compare away from the threshold and with that tolerance
        got = [g for g in out if g.score >= 0.302]
        want = full[k].scores >= 0.302
        assert len(got) == int(want.sum())
        n += len(got)
        if got:
            np.testing.assert_allclose([g.box for g in got], full[k].boxes[want], atol=0.05)
            np.testing.assert_allclose([g.score for g in got], full[k].scores[want], rtol=1e-3)
            assert [g.class_id for g in got] == full[k].classes[want].tolist()
            b = np.array([g.box for g in got])
            assert (b[:, 0] >= 0).all() and (b[:, 2] <= frame.shape[1]).all()
    assert n >= 20
    frame = small_set.image(0)
    K, R, _ = small_set.camera(0)
    flat = Detection((640.0, 100.0, 640.0, 120.0), 0.9, 1)
    assert head.second_stage(frame, [flat], K, R) == [flat]
