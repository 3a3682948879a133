"""Detector benchmarks: CPU latency per 640×480 frame (1 and 2 torch threads) and render cost.

Rows (``dpi-testbed bench --only detector``):
- ``detector.latency``: median wall time of :meth:`UavDetector.detect` on one rendered 640×480
  frame (network + decode + NMS), shipped weights, fused BN, with 1 and 2 threads; the baseline is
  the same network unfused (batch norm kept, eager) in the same process.
- ``detector.latency_onnxruntime``: the same frame through :class:`detectors.yolo.onnx_backend
  .OnnxDetector` (the fused network exported to ONNX, run by ONNX Runtime with 1 and 2 intra-op
  threads; decode and NMS shared), against the torch backend with as many threads in the same
  process. Skipped (no row) when onnxruntime is not installed.
- ``detector.latency_two_stage``: detector plus the second stage
  (:meth:`detectors.wing_head.WingHead.second_stage` on the detections at the operating score, in
  one batch) per frame over 8 rendered frames, 1 and 2 threads; the baseline is the detector alone
  on the same frames in the same process. Skipped when no wing head is shipped. With
  onnxruntime installed, also ``latency_two_stage_onnxruntime``: both stages in ONNX Runtime
  (:class:`~detectors.yolo.onnx_backend.OnnxDetector`, :class:`~detectors.wing_onnx
  .OnnxWingHead`, ``threads`` intra-op threads) against both in torch, same frames and
  process; ``extra.detector_alone_ms`` is the ONNX detector alone.
- ``detector.latency_vs_yolov5n``: our network alone (fused, no decode or NMS) on one rendered
  640×480 frame, against YOLOv5n's architecture (:mod:`detectors.yolo.yolov5n_arch`, random
  weights, fused, 2 classes) on the same input in the same process, 1 and 2 threads: the
  latency comparison with YOLOv5n on this machine rather than on the CPU of its published
  figure.
- ``detector.render``: median ms per synthetic training frame (render + background + effects).
"""

from __future__ import annotations

import copy

import numpy as np

from testbed.benchmarks.registry import BenchContext, BenchRow, median_time, register


@register("detector")
def latency(ctx: BenchContext) -> list[BenchRow]:
    import torch

    from detectors.synth import iter_frames
    from detectors.yolo.infer import UavDetector, load_weights
    from detectors.yolo.model import make_grids, num_parameters
    from detectors.yolo.postprocess import postprocess

    frame = next(iter(iter_frames(1, ctx.seed + 12345))).image
    base_model = load_weights()
    det = UavDetector(copy.deepcopy(base_model))
    unfused = copy.deepcopy(base_model).eval()
    grids = make_grids(480, 640)
    x = torch.from_numpy(frame).permute(2, 0, 1)[None].float() / 255

    def run_unfused() -> None:
        with torch.inference_mode():
            postprocess(unfused(x), grids, det.nms)

    rows = []
    old = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            t = median_time(lambda: det.detect(frame), ctx.repeats(60), warmup=5)
            tb = median_time(run_unfused, ctx.repeats(60), warmup=5)
            rows.append(
                BenchRow(
                    "detector",
                    f"latency_640x480_{n}thread",
                    t * 1e3,
                    "ms",
                    tb * 1e3,
                    t / tb,
                    note="fused vs unfused, same process",
                    extra={"threads": n, "parameters": num_parameters(base_model)},
                )
            )
    finally:
        torch.set_num_threads(old)
    return rows


@register("detector")
def latency_onnxruntime(ctx: BenchContext) -> list[BenchRow]:
    import importlib.util

    if importlib.util.find_spec("onnxruntime") is None:
        return []
    import torch

    from detectors.synth import iter_frames
    from detectors.yolo.infer import UavDetector, load_weights
    from detectors.yolo.onnx_backend import OnnxDetector

    frame = next(iter(iter_frames(1, ctx.seed + 12345))).image
    torch_det = UavDetector(load_weights())
    rows = []
    old = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            onnx_det = OnnxDetector(load_weights(), threads=n)
            t = median_time(lambda d=onnx_det: d.detect(frame), ctx.repeats(60), warmup=5)
            tb = median_time(lambda: torch_det.detect(frame), ctx.repeats(60), warmup=5)
            rows.append(BenchRow("detector", f"latency_onnxruntime_640x480_{n}thread", t * 1e3,
                                 "ms", tb * 1e3, t / tb,
                                 note="ONNX Runtime vs torch (fused), same process",
                                 extra={"threads": n}))
    finally:
        torch.set_num_threads(old)
    return rows


@register("detector")
def latency_two_stage(ctx: BenchContext) -> list[BenchRow]:
    import importlib.util

    import torch

    from detectors.synth import iter_frames
    from detectors.wing_loader import load_wing
    from detectors.yolo.infer import UavDetector, load_weights

    head = load_wing("auto")
    if head is None:
        return []
    frames = list(iter_frames(8, ctx.seed + 23456))
    det = UavDetector.load()
    counter = iter(range(10**9))
    with_ort = importlib.util.find_spec("onnxruntime") is not None

    def one_stage(d=det) -> None:
        d.detect(frames[next(counter) % len(frames)].image)

    def two_stage(d=det, h=head) -> None:
        f = frames[next(counter) % len(frames)]
        h.second_stage(f.image, d.detect(f.image), f.K, f.R_wc)

    n_looked = sum(len(det.detect(f.image)) for f in frames)  # all at the operating score
    extra = {"detections_looked_at_per_frame": n_looked / len(frames),
             "heads": len(getattr(head, "heads", [head]))}
    rows = []
    old = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            t = median_time(two_stage, ctx.repeats(64), warmup=8)
            tb = median_time(one_stage, ctx.repeats(64), warmup=8)
            rows.append(BenchRow("detector", f"latency_two_stage_640x480_{n}thread", t * 1e3,
                                 "ms", tb * 1e3, t / tb,
                                 note="detector + second stage (wing type, verification, "
                                      "refinement) vs detector alone, same 8 frames",
                                 extra={"threads": n, **extra}))
            if not with_ort:
                continue
            from detectors.yolo.onnx_backend import OnnxDetector

            odet = OnnxDetector(load_weights(), threads=n)
            ohead = load_wing("auto", "onnxruntime", threads=n)
            to = median_time(lambda d=odet, h=ohead: two_stage(d, h), ctx.repeats(64),
                             warmup=8)
            to1 = median_time(lambda d=odet: one_stage(d), ctx.repeats(64), warmup=8)
            rows.append(BenchRow("detector", f"latency_two_stage_onnxruntime_640x480_{n}thread",
                                 to * 1e3, "ms", t * 1e3, to / t,
                                 note="detector + second stage in ONNX Runtime vs both in "
                                      "torch, same 8 frames, same process",
                                 extra={"threads": n, "detector_alone_ms": to1 * 1e3, **extra}))
    finally:
        torch.set_num_threads(old)
    return rows


@register("detector")
def latency_vs_yolov5n(ctx: BenchContext) -> list[BenchRow]:
    import torch

    from detectors.synth import iter_frames
    from detectors.yolo.infer import load_weights
    from detectors.yolo.model import CLASS_NAMES, num_parameters
    from detectors.yolo.yolov5n_arch import Yolov5nArch

    frame = next(iter(iter_frames(1, ctx.seed + 12345))).image
    x = torch.from_numpy(frame).permute(2, 0, 1)[None].float() / 255
    ours = copy.deepcopy(load_weights()).fuse()
    torch.manual_seed(ctx.seed)
    ref = Yolov5nArch(len(CLASS_NAMES)).fuse()
    extra = {"parameters": num_parameters(ours), "yolov5n_parameters": num_parameters(ref)}

    def run(model) -> None:
        with torch.inference_mode():
            model(x)

    rows = []
    old = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            t = median_time(lambda: run(ours), ctx.repeats(40), warmup=5)
            tb = median_time(lambda: run(ref), ctx.repeats(40), warmup=5)
            rows.append(BenchRow("detector", f"latency_vs_yolov5n_640x480_{n}thread", t * 1e3,
                                 "ms", tb * 1e3, t / tb,
                                 note="our network vs YOLOv5n's architecture (random weights), "
                                      "both fused, network only, same input and process",
                                 extra={"threads": n, **extra}))
    finally:
        torch.set_num_threads(old)
    return rows


@register("detector")
def render(ctx: BenchContext) -> list[BenchRow]:
    from detectors.synth import SceneRenderer, SynthConfig

    with SceneRenderer(SynthConfig()) as r:
        counter = iter(range(10**9))
        t = median_time(
            lambda: r.frame(np.random.default_rng([ctx.seed, next(counter)])),
            ctx.repeats(60),
            warmup=2,
        )
    return [
        BenchRow(
            "detector",
            "render_frame_640x480",
            t * 1e3,
            "ms",
            note="TinyRenderer windows + procedural background + camera effects",
        )
    ]
