"""ONNX Runtime backend (detectors.yolo.onnx_backend) against the torch backend."""

from __future__ import annotations

import numpy as np
import pytest

from detectors.errors import WeightsError
from detectors.synth import iter_frames
from detectors.yolo.infer import UavDetector, load_weights
from detectors.yolo.onnx_backend import OnnxDetector, export_onnx  # onnxruntime: [test] extra


@pytest.mark.slow
def test_onnx_backend_gives_the_torch_detections():
    """The same fused network in two runtimes: only float32 round-off of differently ordered
    sums differs (relative ≈ 1e-6, i.e. ≈ 1e-4 px on a 640 px frame and ≈ 1e-6 in a score), so
    1e-3 px and 1e-5 are loose bounds that still catch a wrong export (a missing layer, BN not
    folded the same way, a shifted grid)."""
    frames = [f.image for f in iter_frames(8, 4242)]
    torch_det, onnx_det = UavDetector(load_weights()), OnnxDetector(load_weights(), threads=1)
    n = 0
    for f in frames:
        a, b = torch_det.detect(f), onnx_det.detect(f)
        assert [d.class_id for d in a] == [d.class_id for d in b]
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(x.box, y.box, atol=1e-3)
            assert abs(x.score - y.score) < 1e-5
        n += len(a)
    assert n >= 5  # the comparison saw detections, not only empty frames


def test_export_pads_to_multiples_of_32_and_bad_threads_raise(tmp_path):
    import onnxruntime as ort

    path = export_onnx(UavDetector(load_weights()).model, tmp_path / "d.onnx", 70, 100)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert sess.get_inputs()[0].shape == [1, 3, 96, 128]
    with pytest.raises(WeightsError, match="threads"):
        OnnxDetector(load_weights(), threads=0)


def test_onnx_second_stage_gives_the_torch_looks():
    """The shipped second stage in both runtimes, on the detections of rendered frames: the
    same float32 network, so only round-off differs (logits ≈ 1e-6 relative; the softmax and
    the deltas inherit it; measured: 5e-10 on probabilities, 2e-7 on deltas), and 1e-5 is a
    bound that still catches a wrong export (a missing layer, BN folded differently, a
    dropped output). The two-stage detections must be the same. (The batching of crop and
    mirror is shared by both backends and tested in test_detector_wing_head.)"""
    from detectors.wing_loader import load_wing

    det = UavDetector(load_weights())
    torch_stage, onnx_stage = load_wing("auto"), load_wing("auto", "onnxruntime", threads=1)
    n = 0
    for f in iter_frames(8, 4343):
        dets = det.detect(f.image)
        if not dets:
            continue
        boxes = np.array([d.box for d in dets])
        classes = [d.class_id for d in dets]
        a = torch_stage.look_at_boxes(f.image, boxes, classes, f.K, f.R_wc)
        b = onnx_stage.look_at_boxes(f.image, boxes, classes, f.K, f.R_wc)
        np.testing.assert_allclose(a.p_class, b.p_class, atol=1e-5)
        np.testing.assert_allclose(a.p_multirotor, b.p_multirotor, atol=1e-5)
        np.testing.assert_allclose(a.deltas, b.deltas, atol=1e-5)
        sa = torch_stage.second_stage(f.image, dets, f.K, f.R_wc)
        sb = onnx_stage.second_stage(f.image, dets, f.K, f.R_wc)
        assert [d.class_id for d in sa] == [d.class_id for d in sb]
        n += len(dets)
    assert n >= 5


def test_wing_backend_and_threads_are_checked():
    from detectors.errors import ModelConfigError
    from detectors.wing_loader import load_wing

    with pytest.raises(ModelConfigError, match="backend"):
        load_wing("auto", "tensorrt")
    for bad in (0, True, 1.5):
        with pytest.raises(ModelConfigError, match="threads"):
            load_wing("auto", "onnxruntime", threads=bad)
    from detectors.wing_head import WingHead
    from detectors.wing_onnx import OnnxWingHead

    with pytest.raises(WeightsError, match="threads"):
        OnnxWingHead(WingHead.load().net, threads=0)
    with pytest.raises(ModelConfigError, match="empty"):
        load_wing([])
