"""YOLOv5n's architecture (detectors.yolo.yolov5n_arch), the latency reference of the bench,
against YOLOv5's own published figures for ``yolov5n.yaml`` (v6.0, 80 classes)."""

from __future__ import annotations

import torch

from detectors.yolo.yolov5n_arch import Yolov5nArch


def test_yolov5n_has_the_published_size_and_cost():
    """YOLOv5's model summary for yolov5n.yaml: 1 872 157 parameters (unfused) and 4.5
    GFLOPs at 640×640 (2 × multiply-adds); its per-layer table starts 1760 (6×6/2 stem), 4672
    (3×3/2), 4800 (C3) and ends with Detect 115 005. Parameter counts are exact integers, so
    equality; the GFLOPs are published to one decimal, so 4.45–4.55 (the multiply-adds of the
    convolutions, counted by forward hooks)."""
    m = Yolov5nArch(80)
    assert sum(p.numel() for p in m.parameters()) == 1_872_157
    first = [m.b0, m.b1[0], m.b1[1]]
    assert [sum(p.numel() for p in x.parameters()) for x in first] == [1760, 4672, 4800]
    assert sum(p.numel() for p in m.detect.parameters()) == 115_005
    macs = []

    def hook(mod, _inp, out):
        macs.append(out.numel() * mod.in_channels // mod.groups * mod.kernel_size[0]
                    * mod.kernel_size[1])

    for mod in m.modules():
        if isinstance(mod, torch.nn.Conv2d):
            mod.register_forward_hook(hook)
    with torch.inference_mode():
        out = m.eval()(torch.zeros(1, 3, 640, 640))
    assert 4.45e9 <= 2 * sum(macs) <= 4.55e9
    assert [tuple(o.shape) for o in out] == [(1, 255, 80, 80), (1, 255, 40, 40), (1, 255, 20, 20)]


def test_fused_yolov5n_gives_the_same_maps_on_a_640x480_frame():
    """Folding batch norm is exact up to float32 round-off (relative ≈ 1e-6 on outputs of
    order 1, after random BN statistics so that the fold is not an identity)."""
    torch.manual_seed(0)
    m = Yolov5nArch(2)
    for mod in m.modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.5, 2.0)
    m.eval()
    x = torch.rand(1, 3, 480, 640)
    with torch.inference_mode():
        a = m(x)
        b = m.fuse()(x)
    assert [tuple(o.shape) for o in b] == [(1, 21, 60, 80), (1, 21, 30, 40), (1, 21, 15, 20)]
    for u, v in zip(a, b, strict=True):
        torch.testing.assert_close(u, v, rtol=1e-4, atol=1e-4)
